"""`python -m services.pinn [serve]` runs the service node; `train ...` and `infer ...` the CLI."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] == "serve":
        # The node (zenoh) only here, so that the CLI runs without it.
        from services.pinn import node

        return node.main() or 0
    from services.pinn import cli

    return cli.main(argv)


if __name__ == "__main__":
    sys.exit(main())
