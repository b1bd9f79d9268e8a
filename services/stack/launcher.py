"""`make up` = `python -m services.stack`: the embedded stack in the foreground.

A Zenoh router on tcp/127.0.0.1:7447, the five services (the gateway among them) on
http://127.0.0.1:8080 (and the ROS 2 bridge with `PINNBOT_ROS2_BRIDGE=true`), until Ctrl-C (or SIGTERM); then everything is stopped and the exit code
is 0. Start order does not matter: each service's session connects in the background and keeps
retrying until the router is up.

Several pinn replicas: `make up PINN_REPLICAS=2` (`--pinn-replicas 2`): pinn (instance 0) and
pinn-1 (instance 1) on the one data dir (`services.common.replicas` says who asks which).

Several robots: `make up ROBOTS="arm0=planar2r arm1=planar2r:0.3,0.25 arm2=kuka_iiwa"`, which is
`--robot arm0=planar2r --robot arm1=planar2r:0.3,0.25 --robot arm2=kuka_iiwa` here: a sim_robot and
a perception per robot, one orchestrator, pinn and gateway for all (`services.stack.robots`).

`--router-only` runs just the router (this is how `EmbeddedStack` starts its router process).
A router links to other routers with `--connect tcp/<host>:<port>` (repeatable; retried for ever
in the background, so either side may start first), and `--config deploy/zenoh/robot-host.json5`
starts from a Zenoh configuration file, which `--listen`/`--connect` then override: see the
README's "Two hosts".

Mutual TLS: `make up TLS_DIR=out/pki` (`PINNBOT_ZENOH_TLS_DIR`, or `--tls-dir`) makes the
certificates when missing (`services.stack.pki`) and starts the stack on them: the router on
tls/127.0.0.1:<router-port> applying the access rules (`services.common.access`), each service
presenting its own identity. A router asked to listen beyond loopback without TLS refuses to
start (exit code 2, naming PINNBOT_ZENOH_TLS_DIR) unless PINNBOT_ZENOH_INSECURE=true.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

from pydantic import ValidationError

from services.common.codec import validation_summary
from services.common.runtime import configure_logging, stop_event_on_signals
from services.common.settings import ServiceSettings
from services.stack.robots import parse_robots
from services.stack.stack import EmbeddedStack, StackError, services_from_env

log = logging.getLogger("services.stack")


def router_config(
    listen: list[str] | None,
    connect: list[str] | None,
    config_file: Path | None = None,
    tls_dir: Path | None = None,
    insecure: bool = False,
):
    """A router's Zenoh configuration: the file's (mode forced to router) or the project's defaults
    (`services.common.bus.zenoh_config`, multicast scouting off), then the given listen and
    connect endpoints over it. Routers it connects to are retried for ever and never end it.

    With `tls_dir` (a folder of `make pki`) it is the `router` identity on mutual TLS and applies
    the access rules (`services.common.access`); every endpoint, the file's too, must be `tls/`.
    Without, a plain listener beyond loopback is refused unless `insecure`: ValueError naming
    the setting, as for a service (`services.common.bus.endpoint_problems`)."""
    import zenoh

    from services.common.bus import (
        bus_problems,
        configured_endpoints,
        endpoint_problems,
        insert_tls,
        zenoh_config,
    )

    settings = ServiceSettings(
        zenoh_mode="router",
        zenoh_listen=listen or [],
        zenoh_connect=connect or [],
        zenoh_tls_dir=tls_dir,
        zenoh_tls_identity="router",
        zenoh_insecure=insecure,
    )
    if config_file is not None:
        problems = [p for p in bus_problems(settings) if p.startswith("zenoh_tls_dir")]
        if problems:
            raise ValueError("; ".join(problems))
        conf = zenoh.Config.from_file(str(config_file))
        conf.insert_json5("mode", '"router"')
        if tls_dir is not None:
            insert_tls(conf, settings)
    else:
        conf = zenoh_config(settings)
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    if connect or config_file is not None:
        conf.insert_json5("connect/timeout_ms", "-1")
        conf.insert_json5("connect/exit_on_failure", "false")
    # What the router will listen on and dial in the end (a file's endpoints included).
    problems = endpoint_problems(
        configured_endpoints(conf, "listen/endpoints", "router"),
        configured_endpoints(conf, "connect/endpoints", "router"),
        tls=tls_dir is not None,
        insecure=insecure,
    )
    if problems:
        raise ValueError("; ".join(problems))
    return conf


def run_router(
    listen: list[str] | None,
    stop,
    connect: list[str] | None = None,
    config_file: Path | None = None,
    tls_dir: Path | None = None,
    insecure: bool = False,
) -> int:
    import zenoh

    zenoh.try_init_log_from_env()
    try:
        conf = router_config(listen, connect, config_file, tls_dir, insecure)
    except ValueError as exc:
        log.error("router: %s", exc)
        return 2
    with zenoh.open(conf):
        log.info(
            "zenoh router listening on %s, linked to %s%s%s",
            ", ".join(listen or ["(the config's)"]),
            ", ".join(connect or []) or "no other router",
            f", config {config_file}" if config_file else "",
            f", mutual TLS with access rules ({tls_dir})" if tls_dir else "",
        )
        stop.wait()
    return 0


def run_stack(args: argparse.Namespace, stop) -> int:
    stack = EmbeddedStack(
        router_port=args.router_port,
        http_port=args.http_port,
        data_dir=args.data_dir,
        log_dir=args.log_dir,
        inherit_output=args.log_dir is None,
        services=services_from_env(),  # PINNBOT_ROS2_BRIDGE=true adds the ROS 2 bridge
        robots=args.robots or None,
        pinn_replicas=args.pinn_replicas,
        tls_dir=args.tls_dir,
    )
    with stack:
        started = time.monotonic()
        ready = False
        died_reported: set[str] = set()
        while not stop.wait(0.5):
            if not ready:
                try:
                    ready = not stack.missing()
                except Exception as exc:  # noqa: BLE001 - the router may still be starting
                    log.debug("not ready yet: %s", exc)
                if ready:
                    log.info(
                        "ready after %.1f s: router %s, gateway %s, web console %s/ (Ctrl-C stops)",
                        time.monotonic() - started,
                        stack.router_endpoint,
                        stack.base_url,
                        stack.base_url,
                    )
            for name in stack.process_names:
                if not stack.alive(name) and name not in died_reported:
                    died_reported.add(name)
                    log.error("%s exited with code %s", name, stack.returncode(name))
        log.info("stopping the stack")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--router-only", action="store_true", help="run only the Zenoh router")
    parser.add_argument("--router-port", type=int, default=7447)
    parser.add_argument(
        "--listen",
        action="append",
        help="router listen endpoint (default tcp/127.0.0.1:<router-port>)",
    )
    parser.add_argument(
        "--connect", action="append", help="--router-only: another router to link to (repeatable)"
    )
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        help="--router-only: a Zenoh JSON5 configuration to start from",
    )
    parser.add_argument(
        "--tls-dir",
        type=Path,
        default=None,
        help="mutual TLS with the certificates of this folder (`make pki`), the router on "
        "tls/127.0.0.1:<router-port> with the access rules (default: PINNBOT_ZENOH_TLS_DIR)",
    )
    parser.add_argument("--http-port", type=int, default=8080)
    parser.add_argument("--data-dir", type=Path, default=Path("out/data"))
    parser.add_argument(
        "--log-dir",
        type=Path,
        default=None,
        help="service logs to files here (default: this terminal)",
    )
    parser.add_argument("--log-level", default="INFO")
    parser.add_argument(
        "--robot",
        action="append",
        default=[],
        metavar="ID=ARM[:L1,L2] | ID=PATH[:TIP][?XACRO_ARGS]",
        help="a robot of the stack (repeat for several), e.g. arm1=planar2r:0.3,0.25, "
        "arm2=kuka_iiwa or ur=path/to/arm.urdf:tool0 (a .urdf or .xacro; xacro arguments "
        "comma-separated after ?); default: one robot, arm0, of PINNBOT_ARM",
    )
    parser.add_argument(
        "--pinn-replicas",
        type=int,
        default=1,
        metavar="N",
        help="pinn processes sharing the data dir (default 1); the loop and the gateway spread over them",
    )
    args = parser.parse_args(argv)
    if args.pinn_replicas < 1:
        parser.error("--pinn-replicas: at least 1")
    try:
        args.robots = parse_robots(args.robot)
    except ValueError as exc:
        parser.error(str(exc))
    try:
        # The bus's own settings of this environment: PINNBOT_ZENOH_TLS_DIR, _INSECURE.
        bus = ServiceSettings()
    except ValidationError as exc:
        print(
            f"services.stack: bad settings (PINNBOT_ZENOH_*): {validation_summary(exc)}",
            file=sys.stderr,
        )
        return 2
    if args.tls_dir is None:
        args.tls_dir = bus.zenoh_tls_dir
    configure_logging(args.log_level)
    stop = stop_event_on_signals()
    if args.router_only:
        scheme = "tcp" if args.tls_dir is None else "tls"
        listen = args.listen or (
            None if args.config else [f"{scheme}/127.0.0.1:{args.router_port}"]
        )
        return run_router(
            listen,
            stop,
            connect=args.connect,
            config_file=args.config,
            tls_dir=args.tls_dir,
            insecure=bus.zenoh_insecure,
        )
    if args.connect or args.config:
        parser.error("--connect and --config go with --router-only")
    try:
        return run_stack(args, stop)
    except StackError as exc:
        log.error("%s", exc)
        return 1


if __name__ == "__main__":
    sys.exit(main())
