"""Training figures as PNG bytes, for both model families' plots (`planar.plots`,
`spatial.plots`): matplotlib's off-screen `Figure` and a figure's PNG, and the file name the loss
curve has in a model's folder.

matplotlib is imported on the first figure, not with this module: it costs about a second of
start-up, which a training job that plots nothing (or the node, which plots nothing) never pays.
"""

from __future__ import annotations

import io

LOSS_PNG = "loss.png"


def figure_class():
    """matplotlib's `Figure`, on the Agg backend (no display here)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    return Figure


def png_bytes(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return buf.getvalue()
