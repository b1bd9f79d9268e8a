"""The embedded stack: a Zenoh router and the five services as processes on this machine.

    with EmbeddedStack(router_port=free_port(), http_port=free_port(), data_dir=tmp) as stack:
        stack.wait_ready(timeout=90)
        ... stack.base_url, stack.router_endpoint, stack.pids, stack.kill("pinn"), stack.restart("pinn")

The router is a Python Zenoh session in router mode in its own process
(`python -m services.stack --router-only`), so that a fault test can kill and
restart it like any service. Each service is `python -m services.<name>` in its own process group
(`process.StackProcess`); `stop()` sends SIGTERM to every group, then SIGKILL to those still
alive after the grace period, the router last so that the services can close their sessions.
`wait_ready` polls the bus until every service is there (`readiness`).

The services run as Zenoh peers that connect to the router and listen on a loopback port of
their own: the router tells each about the others, and they then talk directly, which halves the
loop's per-hop latency against routing every message through the router (clients). Sessions that
tests or tools open against `router_endpoint` still work in client mode.

Mutual TLS: `EmbeddedStack(tls_dir=<a folder of make pki>)` runs the router on
tls/127.0.0.1:<port> with the access rules (`services.common.access`) and every service on tls/
endpoints presenting its own identity; the stack's own session is the read-only `observer`.

Several robots: `EmbeddedStack(robots=parse_robots(["arm0=planar2r", "arm1=planar2r:0.3,0.25"]))`
runs a sim_robot and a perception per robot (processes `sim_robot.arm1`, `perception.arm1`, see
`services.stack.robots`) and one orchestrator, pinn and gateway for all; `kill("sim_robot")` and
the other plain names then mean the first robot's. Without `robots`, one robot as before, its
processes named `sim_robot` and `perception`.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import sys
import time
from pathlib import Path
from typing import Self

from services.common import access, keys
from services.stack import readiness
from services.stack.process import PROJECT_ROOT, StackProcess
from services.stack.robots import PER_ROBOT, RobotSpec, process_name, robot_env, robots_env

log = logging.getLogger(__name__)
SERVICES = ("pinn", "sim_robot", "perception", "orchestrator", "gateway")
"""Start order: pinn first, it is the slowest to be ready (torch, and the first model)."""
ROUTER = "router"
LOOP_REALTIME_PRIORITY = 10
"""SCHED_FIFO priority of sim_robot, perception, orchestrator and pinn in the embedded stack:
measured (`bench.soak`), it takes the loop's end_to_end p99 under 50 HTTP clients from ~30 ms to
~5 ms on two cores; low among real-time priorities (the kernel's own threads run above 50)."""
OPTIONAL = {"ros2_bridge": "PINNBOT_ROS2_BRIDGE"}
"""Services the stack runs only when their switch is on: `PINNBOT_ROS2_BRIDGE=true make up`
adds the ROS 2 bridge (`services/ros2_bridge`)."""
_TRUE, _FALSE = ("1", "true", "yes", "on"), ("", "0", "false", "no", "off")


def pinn_process(instance: str) -> str:
    """The stack's process name of the pinn replica `instance` (`pinn`, `pinn-1`, ...)."""
    return "pinn" if instance == "0" else f"pinn-{instance}"


class StackError(RuntimeError):
    """A process of the stack died, or the stack did not become ready in time."""


def services_from_env(env: dict[str, str] | None = None) -> tuple[str, ...]:
    """The default services, then each optional one whose switch (`OPTIONAL`) is on in `env`;
    StackError naming the variable for a value that is neither on nor off."""
    env = os.environ if env is None else env
    chosen = list(SERVICES)
    for service, variable in OPTIONAL.items():
        value = env.get(variable, "").strip().lower()
        if value not in _TRUE + _FALSE:
            raise StackError(f"{variable}: expected true or false, got {env[variable]!r}")
        if value in _TRUE:
            chosen.append(service)
    return tuple(chosen)


class EmbeddedStack:
    """Router + pinn + sim_robot + perception + orchestrator + gateway as processes."""

    def __init__(
        self,
        router_port: int = 7447,
        http_port: int = 8080,
        data_dir: Path = Path("out/data"),
        env: dict[str, str] | None = None,
        log_dir: Path | None = None,
        *,
        inherit_output: bool = False,
        zenoh_mode: str = "peer",
        robot: str = keys.DEFAULT_ROBOT,
        services: tuple[str, ...] = SERVICES,
        stop_grace_s: float = 10.0,
        python: str = sys.executable,
        robots: list[RobotSpec] | None = None,
        pinn_replicas: int = 1,
        tls_dir: Path | None = None,
        router_listen: tuple[str, ...] = (),
    ) -> None:
        """`router_listen`: endpoints the router listens on besides its loopback one (e.g. a
        veth address another network namespace reaches; off loopback only with `tls_dir`)."""
        if pinn_replicas < 1:
            raise ValueError(f"pinn_replicas: at least 1, got {pinn_replicas}")
        self.tls_dir = None if tls_dir is None else Path(tls_dir).resolve()
        self.router_port = router_port
        self.http_port = http_port
        self.data_dir = Path(data_dir).resolve()
        self.log_dir = (
            None if inherit_output else Path(log_dir or self.data_dir.parent / "logs").resolve()
        )
        self.robots = list(robots) if robots else None
        self.robot = self.robots[0].robot_id if self.robots else robot
        self.services = tuple(services)
        self.pinn_replicas = pinn_replicas if "pinn" in self.services else 0
        self.stop_grace_s = stop_grace_s
        scheme = "tcp" if self.tls_dir is None else "tls"
        self.router_endpoint = f"{scheme}/127.0.0.1:{router_port}"
        self.base_url = f"http://127.0.0.1:{http_port}"
        # The caller's PINNBOT_* settings reach the services (e.g. PINNBOT_API_TOKEN); the bus,
        # the data dir and the port are the stack's own.
        base_env = dict(os.environ)
        base_env["PYTHONPATH"] = os.pathsep.join(
            p for p in (str(PROJECT_ROOT), os.environ.get("PYTHONPATH", "")) if p
        )
        base_env["PYTHONUNBUFFERED"] = "1"
        for own in (
            "PINNBOT_ZENOH_MODE",
            "PINNBOT_ZENOH_CONNECT",
            "PINNBOT_ZENOH_LISTEN",
            "PINNBOT_ZENOH_TLS_DIR",
            # each process presents its own kind (load_settings), the router `router`
            "PINNBOT_ZENOH_TLS_IDENTITY",
        ):
            base_env.pop(own, None)
        if self.tls_dir is not None:
            # The router's process reads it too (`--router-only`): tls/ and the access rules.
            base_env["PINNBOT_ZENOH_TLS_DIR"] = str(self.tls_dir)
        service_env = {
            **base_env,
            "PINNBOT_ZENOH_MODE": zenoh_mode,
            "PINNBOT_ZENOH_CONNECT": self.router_endpoint,
            "PINNBOT_DATA_DIR": str(self.data_dir),
            "PINNBOT_GATEWAY_HTTP_PORT": str(http_port),
            "PINNBOT_GATEWAY_PINN_REPLICAS": str(pinn_replicas),
        }
        # The loop's services under SCHED_FIFO (services/common/priority.py says why), unless the
        # caller's environment says otherwise; without the privilege they run normal, with a warning.
        service_env.setdefault("PINNBOT_REALTIME_PRIORITY", str(LOOP_REALTIME_PRIORITY))
        if zenoh_mode == "peer":
            # Peers listen too, on a loopback port of their own, so that the others reach them directly.
            service_env["PINNBOT_ZENOH_LISTEN"] = f"{scheme}/127.0.0.1:0"
        service_env.update(env or {})
        self._processes: dict[str, StackProcess] = {
            ROUTER: StackProcess(
                ROUTER,
                [
                    python,
                    "-m",
                    "services.stack",
                    "--router-only",
                    "--router-port",
                    str(router_port),
                    *(
                        arg
                        for endpoint in (
                            (self.router_endpoint, *router_listen) if router_listen else ()
                        )
                        for arg in ("--listen", endpoint)
                    ),
                ],
                base_env,
                self._log_path(ROUTER),
            )
        }
        for name in self.services:
            cmd = [python, "-m", f"services.{name}"]
            if not self.robots:
                self._processes[name] = StackProcess(
                    name, cmd, dict(service_env), self._log_path(name)
                )
            elif name in PER_ROBOT:
                for r in self.robots:
                    pname = process_name(name, r.robot_id)
                    self._processes[pname] = StackProcess(
                        pname, cmd, {**service_env, **robot_env(r)}, self._log_path(pname)
                    )
            else:
                self._processes[name] = StackProcess(
                    name, cmd, {**service_env, **robots_env(self.robots)}, self._log_path(name)
                )
            if name == "pinn":
                # More replicas of pinn on the same data dir: `pinn-1`, ... (instances 1, ...).
                first = self._processes["pinn"]
                for i in range(1, pinn_replicas):
                    pname = pinn_process(str(i))
                    self._processes[pname] = StackProcess(
                        pname, cmd, {**first.env, "PINNBOT_INSTANCE": str(i)}, self._log_path(pname)
                    )
        self._session = None
        self._started = False

    def _proc(self, name: str) -> StackProcess:
        """The process `name`; a per-robot service's plain name is the first robot's."""
        if name not in self._processes and name in PER_ROBOT and self.robots:
            name = process_name(name, self.robot)
        return self._processes[name]

    @property
    def process_names(self) -> list[str]:
        """Every process of the stack, the router first."""
        return list(self._processes)

    def _log_path(self, name: str) -> Path | None:
        return None if self.log_dir is None else self.log_dir / f"{name}.log"

    # ------------------------------------------------------------ lifecycle

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self, router_last: bool = False) -> EmbeddedStack:
        """Start every process; `router_last` starts the services first (they wait for it)."""
        if self._started:
            return self
        if self.tls_dir is not None:
            self._check_tls()
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self._started = True
        order = [p for n, p in self._processes.items() if n != ROUTER]
        order = (
            [*order, self._processes[ROUTER]] if router_last else [self._processes[ROUTER], *order]
        )
        try:
            for process in order:
                process.start()
        except Exception:
            self.stop()
            raise
        log.info(
            "embedded stack starting: router %s, gateway %s, data %s",
            self.router_endpoint,
            self.base_url,
            self.data_dir,
        )
        return self

    def _check_tls(self) -> None:
        """Every identity the stack runs has its files in `tls_dir` (else each process would exit
        on its own, naming the file): StackError naming the first bad one."""
        from services.common.tls import TlsFileError, check_identity

        for identity in (access.ROUTER, *self.services, access.OBSERVER):
            try:
                check_identity(self.tls_dir, identity)
            except TlsFileError as exc:
                raise StackError(
                    f"PINNBOT_ZENOH_TLS_DIR: {exc} (make pki TLS_DIR={self.tls_dir})"
                ) from None

    def stop(self) -> None:
        """SIGTERM every service group, SIGKILL those alive after the grace period; the router last."""
        if self._session is not None:
            with contextlib.suppress(Exception):  # the session may already be closing
                self._session.close()
            self._session = None
        services = [p for name, p in self._processes.items() if name != ROUTER]
        self._stop_all(services)
        self._stop_all([self._processes[ROUTER]])
        self._started = False

    def _stop_all(self, processes: list[StackProcess]) -> None:
        for p in processes:
            p.signal(signal.SIGTERM)
        deadline = time.monotonic() + self.stop_grace_s
        for p in processes:
            if not p.wait(max(0.0, deadline - time.monotonic())):
                log.warning(
                    "%s did not stop within %.0f s of SIGTERM: SIGKILL", p.name, self.stop_grace_s
                )
                p.signal(signal.SIGKILL)
                p.wait(5.0)
            p.close_log()

    # ------------------------------------------------------------ faults

    @property
    def pids(self) -> dict[str, int]:
        return {name: p.pid for name, p in self._processes.items() if p.alive()}

    def returncode(self, name: str) -> int | None:
        proc = self._proc(name).proc
        return None if proc is None else proc.poll()

    def alive(self, name: str) -> bool:
        return self._proc(name).alive()

    def kill(self, name: str, sig: int = signal.SIGKILL) -> None:
        """Send `sig` to the process group of `name` ("router" or a service)."""
        self._proc(name).signal(sig)

    def restart(self, name: str, sig: int = signal.SIGTERM) -> None:
        """Stop `name` (with `sig`, then SIGKILL after the grace period) and start it again."""
        process = self._proc(name)
        if process.alive():
            process.signal(sig)
            if not process.wait(self.stop_grace_s):
                process.signal(signal.SIGKILL)
                process.wait(5.0)
        process.close_log()
        process.start()

    def log(self, name: str, chars: int = 4000) -> str:
        return self._proc(name).tail(chars)

    def logs(self, chars: int = 2000) -> str:
        return "\n".join(f"----- {name}\n{p.tail(chars)}" for name, p in self._processes.items())

    # ------------------------------------------------------------ readiness

    @property
    def session(self):
        """A client session of the stack's own (for readiness checks and tools), opened lazily.

        Unlike the services' sessions it gives up after 2 s when the router is unreachable
        (zenoh.ZError), so that `wait_ready` can report a router that never came up.
        """
        if self._session is None:
            import zenoh

            from services.common.bus import zenoh_config
            from services.common.settings import ServiceSettings

            conf = zenoh_config(
                ServiceSettings(
                    zenoh_mode="client",
                    zenoh_connect=[self.router_endpoint],
                    zenoh_tls_dir=self.tls_dir,
                    zenoh_tls_identity=access.OBSERVER,  # it reads only: tokens, models, descriptions
                )
            )
            conf.insert_json5("connect/timeout_ms", "2000")
            conf.insert_json5("connect/exit_on_failure", "true")
            self._session = zenoh.open(conf)
        return self._session

    def check_alive(self) -> None:
        for name, p in self._processes.items():
            if p.proc is not None and not p.alive():
                raise StackError(f"{name} exited with code {p.proc.returncode}\n{p.tail()}")

    def missing(self) -> list[str]:
        """What keeps the stack from being ready (empty when ready; `readiness.missing`)."""
        return readiness.missing(
            self.session,
            services=self.services,
            robots=self.robots,
            robot=self.robot,
            pinn_replicas=self.pinn_replicas,
            base_url=self.base_url,
        )

    def wait_ready(self, timeout: float = 120.0, interval: float = 0.25) -> None:
        """Until every service's liveliness token is present and a model is deployed for the robot
        (and the gateway answers /healthz when there is one); StackError on a death or timeout."""
        deadline = time.monotonic() + timeout
        missing: list[str] = ["everything"]
        while time.monotonic() < deadline:
            self.check_alive()
            try:
                missing = self.missing()
            except Exception as exc:  # noqa: BLE001 - zenoh.ZError: the router is not reachable yet
                missing = [f"the router at {self.router_endpoint} ({exc})"]
            if not missing:
                log.info("embedded stack ready")
                return
            time.sleep(interval)
        raise StackError(
            f"stack not ready after {timeout:.0f} s; missing: {', '.join(missing)}\n{self.logs()}"
        )
