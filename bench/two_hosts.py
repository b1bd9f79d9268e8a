"""The loop across two hosts, simulated with network namespaces (root): `python -m bench.two_hosts`.

    sudo .venv/bin/python -m bench.two_hosts [--placements 5] [--delay-ms 1] [--loss 0.005] [--cut-s 3]

Two namespaces joined by a link with `delay_ms` each way and `loss` per frame each way
(`bench.netns`): the robot host (a Zenoh router, sim_robot, perception) and the compute host (a
router linked router-to-router to the robot's, pinn, orchestrator, gateway). The routers start
from deploy/zenoh/robot-host.json5 and compute-host.json5 with the addresses of this run. From
the compute side, objects are placed one at a time through the gateway (`POST
/robots/arm0/objects`) and each must be reached (the end effector within 2 mm, watched from the
robot side by `bench.joint_watch`); the loop's `end_to_end` latency comes from `GET
/robots/arm0/latency`. Then the link is cut for `cut_s` and an object appears on the robot's
table meanwhile (placed from the robot's side): the arm must hold still (sim_robot's watchdog:
no targets cross) with the object in view, and the loop must come back by itself when the link
returns, and reach that object and the next one.

First the same placements run on one host (one namespace, one router, no delay) for the
one-host p50; `--rounds N` alternates the two layouts N times and reports the medians across
rounds (a shared box's load drifts between two runs). Prints the table; exit 0 only when every object was reached and the outage
behaved. Everything it set up (processes by process group, namespaces, links) is removed on
every exit, Ctrl-C and SIGTERM included. Namespace names carry the pid; the ports are the
namespaces' own, so runs do not collide.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import secrets
import signal
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path

from bench.common import machine
from bench.netns import PROJECT_ROOT, Hosts, Link, NsProcess, entered, namespaces_permitted
from bench.two_hosts_calc import (
    RELATIVES,
    combine,
    ee_error,
    failures,
    first_reached,
    hold_verdict,
    place_target,
    resume_verdict,
    table,
)

log = logging.getLogger("bench.two_hosts")

ROBOT_ADDR, COMPUTE_ADDR = "10.77.0.1", "10.77.0.2"
ROUTER_PORT, HTTP_PORT = 7447, 8080
DEPLOY = PROJECT_ROOT / "deploy" / "zenoh"
ROBOT_SIDE, COMPUTE_SIDE = ("sim_robot", "perception"), ("pinn", "orchestrator", "gateway")


class JointFeed:
    """The joint states `bench.joint_watch` writes to its log, read as they come."""

    def __init__(self, process: NsProcess) -> None:
        self.process = process
        self.states: list[dict] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        with open(self.process.log_path, "rb") as f:
            buffer = b""
            while not self._stop.is_set():
                chunk = f.read()
                if not chunk:
                    time.sleep(0.01)
                    continue
                buffer += chunk
                *lines, buffer = buffer.split(b"\n")
                for line in lines:
                    try:
                        item = json.loads(line)
                    except ValueError:
                        continue
                    if "position" in item:
                        self.states.append(item)

    @property
    def latest(self) -> dict | None:
        return self.states[-1] if self.states else None

    def close(self) -> None:
        self._stop.set()


@dataclass
class Site:
    """One run's stack: the namespace of the gateway, its URL, the joint feed, the link (if any)."""

    hosts: Hosts
    compute_ns: str
    base_url: str
    feed: JointFeed
    link: Link | None = None
    token: str | None = None
    robot_ns: str = ""
    robot_router: str = ""
    tls_dir: Path | None = None

    def http(self, method: str, path: str, body: dict | None = None, timeout: float = 10.0):
        """(status, JSON body) of a request to the gateway, sent from the compute namespace."""
        headers = {"Content-Type": "application/json"}
        if self.token:
            headers["Authorization"] = f"Bearer {self.token}"
        data = None if body is None else json.dumps(body).encode()
        request = urllib.request.Request(
            self.base_url + path, data=data, method=method, headers=headers
        )
        with entered(self.compute_ns):
            try:
                with urllib.request.urlopen(request, timeout=timeout) as response:
                    return response.status, json.loads(response.read() or b"null")
            except urllib.error.HTTPError as exc:
                return exc.code, json.loads(exc.read() or b"null")


def service_env(
    connect: str,
    data_dir: Path,
    http_host: str,
    extra: dict[str, str],
    tls_dir: Path | None = None,
) -> dict[str, str]:
    """The environment of a service: this one's, the bus and data dir of the run, `extra` over it;
    with `tls_dir` on mutual TLS (each presents its own kind's certificate)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PINNBOT_ZENOH_")}
    env.update(
        {
            "PYTHONPATH": os.pathsep.join(
                p for p in (str(PROJECT_ROOT), os.environ.get("PYTHONPATH", "")) if p
            ),
            "PYTHONUNBUFFERED": "1",
            # Peers listen on their namespace's loopback: they meet the peers of their own host
            # directly, and everything across the link goes router to router.
            "PINNBOT_ZENOH_MODE": "peer",
            "PINNBOT_ZENOH_CONNECT": connect,
            "PINNBOT_ZENOH_LISTEN": f"{'tcp' if tls_dir is None else 'tls'}/127.0.0.1:0",
            "PINNBOT_DATA_DIR": str(data_dir),
            "PINNBOT_GATEWAY_HTTP_HOST": http_host,
            "PINNBOT_GATEWAY_HTTP_PORT": str(HTTP_PORT),
        }
    )
    if tls_dir is not None:
        env["PINNBOT_ZENOH_TLS_DIR"] = str(tls_dir)
    env.update(extra)
    return env


def tls_env(env: dict[str, str], tls_dir: Path | None, identity: str) -> dict[str, str]:
    """`env` for a tool's session (joint_watch) as `identity`, when the run is on TLS."""
    if tls_dir is None:
        return env
    return {**env, "PINNBOT_ZENOH_TLS_DIR": str(tls_dir), "PINNBOT_ZENOH_TLS_IDENTITY": identity}


def make_two_host_pki(tls_dir: Path) -> Path:
    """The CA and identities of a two-host run: the routers' certificate names both addresses
    (the compute router dials the robot's; each host's services dial their own)."""
    from services.stack.pki import make_pki

    make_pki(tls_dir, router_names=[ROBOT_ADDR, COMPUTE_ADDR])
    return tls_dir


def _py(*args: str) -> list[str]:
    return [sys.executable, *args]


def start_two_hosts(
    hosts: Hosts,
    data_dir: Path,
    delay_ms: float,
    loss: float,
    link_kind: str,
    extra: dict[str, str],
    token: str | None = None,
    tls_dir: Path | None = None,
) -> Site:
    """The two hosts; with `tls_dir` (`make_two_host_pki`) every link is mutual TLS with the
    access rules (the routers, the services, the watcher as `observer`), plain TCP otherwise."""
    robot, compute = hosts.namespace("r"), hosts.namespace("c")
    link = hosts.link(
        robot,
        f"{ROBOT_ADDR}/24",
        compute,
        f"{COMPUTE_ADDR}/24",
        delay_ms=delay_ms,
        loss=loss,
        kind=link_kind,
    )
    scheme = "tcp" if tls_dir is None else "tls"
    robot_router, compute_router = (
        f"{scheme}/{ROBOT_ADDR}:{ROUTER_PORT}",
        f"{scheme}/{COMPUTE_ADDR}:{ROUTER_PORT}",
    )
    base = {k: v for k, v in os.environ.items() if not k.startswith("PINNBOT_ZENOH_")} | {
        "PYTHONPATH": str(PROJECT_ROOT),
        "PYTHONUNBUFFERED": "1",
    }
    if tls_dir is None:
        # The routers listen on their namespace's address of the link, on plain TCP: allowed
        # beyond loopback only with PINNBOT_ZENOH_INSECURE (the namespaces reach nothing else).
        base["PINNBOT_ZENOH_INSECURE"] = "1"
    else:
        base["PINNBOT_ZENOH_TLS_DIR"] = str(tls_dir)  # the routers: `router`, with the rules
    hosts.start(
        "router.robot",
        robot,
        _py(
            "-m",
            "services.stack",
            "--router-only",
            "--config",
            str(DEPLOY / "robot-host.json5"),
            "--listen",
            robot_router,
        ),
        base,
    )
    hosts.start(
        "router.compute",
        compute,
        _py(
            "-m",
            "services.stack",
            "--router-only",
            "--config",
            str(DEPLOY / "compute-host.json5"),
            "--listen",
            compute_router,
            "--connect",
            robot_router,
        ),
        base,
    )
    for name in COMPUTE_SIDE:
        hosts.start(
            name,
            compute,
            _py("-m", f"services.{name}"),
            service_env(compute_router, data_dir, COMPUTE_ADDR, extra, tls_dir),
        )
    for name in ROBOT_SIDE:
        hosts.start(
            name,
            robot,
            _py("-m", f"services.{name}"),
            service_env(robot_router, data_dir, ROBOT_ADDR, extra, tls_dir),
        )
    watch = hosts.start(
        "joint_watch",
        robot,
        _py("-m", "bench.joint_watch", "--connect", robot_router),
        tls_env(base, tls_dir, "observer"),
    )
    return Site(
        hosts,
        compute,
        f"http://{COMPUTE_ADDR}:{HTTP_PORT}",
        JointFeed(watch),
        link,
        token,
        robot,
        robot_router,
        tls_dir,
    )


def start_one_host(
    hosts: Hosts, data_dir: Path, extra: dict[str, str], token: str | None = None
) -> Site:
    only = hosts.namespace("s")
    router = f"tcp/127.0.0.1:{ROUTER_PORT}"
    base = dict(os.environ, PYTHONPATH=str(PROJECT_ROOT), PYTHONUNBUFFERED="1")
    hosts.start(
        "router", only, _py("-m", "services.stack", "--router-only", "--listen", router), base
    )
    for name in COMPUTE_SIDE + ROBOT_SIDE:
        hosts.start(
            name,
            only,
            _py("-m", f"services.{name}"),
            service_env(router, data_dir, "127.0.0.1", extra),
        )
    watch = hosts.start(
        "joint_watch", only, _py("-m", "bench.joint_watch", "--connect", router), base
    )
    return Site(hosts, only, f"http://127.0.0.1:{HTTP_PORT}", JointFeed(watch), None, token)


def wait_ready(site: Site, timeout: float) -> None:
    """Until the gateway's /readyz is 200 and joint states come; RuntimeError naming what is missing."""
    deadline, last = time.monotonic() + timeout, "no answer"
    while time.monotonic() < deadline:
        dead = [p for p in site.hosts.processes if not p.alive()]
        if dead:
            raise RuntimeError(
                f"{dead[0].name} exited with {dead[0].proc.returncode}:\n{dead[0].tail()}"
            )
        try:
            status, body = site.http("GET", "/readyz", timeout=2.0)
            last = f"/readyz {status}: {body.get('missing') if isinstance(body, dict) else body}"
            if status == 200 and site.feed.latest is not None:
                return
        except (OSError, ValueError) as exc:
            last = str(exc)
        time.sleep(0.5)
    logs = "\n".join(f"----- {p.name}\n{p.tail(1500)}" for p in site.hosts.processes)
    raise RuntimeError(f"not ready after {timeout:.0f} s: {last}\n{logs}")


def place(site: Site, relative: tuple[float, float]) -> dict:
    target = place_target(site.feed.latest["position"], relative)
    status, body = site.http("POST", "/robots/arm0/objects", {"position": target})
    if status != 201:
        raise RuntimeError(f"POST /robots/arm0/objects: {status} {body}")
    return body


def remove(site: Site, obj: dict) -> None:
    site.http("DELETE", f"/robots/arm0/objects/{obj['object_id']}")


def wait_reached(site: Site, obj: dict, since: float, timeout: float) -> float | None:
    """Seconds from `since` until the end effector was within 2 mm of `obj`; None if not in `timeout`."""
    deadline = since + timeout
    while time.time() < deadline:
        t = first_reached(site.feed.states[-2000:], obj["position"], since)
        if t is not None:
            return t - since
        time.sleep(0.02)
    return None


def run_placements(site: Site, count: int, timeout: float) -> dict:
    """Place `count` objects one at a time; each is removed once reached (or timed out)."""
    reached, times = 0, []
    started = time.time()
    for i in range(count):
        obj = place(site, RELATIVES[i % len(RELATIVES)])
        took = wait_reached(site, obj, time.time(), timeout)
        remove(site, obj)
        if took is not None:
            reached += 1
            times.append(took)
        else:
            log.warning(
                "object %s not reached in %.0f s (error %.4f m)",
                obj["object_id"],
                timeout,
                ee_error(site.feed.latest, obj["position"]),
            )
        time.sleep(0.3)  # the loop sees the table empty before the next one
    window = max(1.0, time.time() - started)
    status, latency = site.http("GET", f"/robots/arm0/latency?window_s={window:.1f}")
    stages = (latency or {}).get("stages", {}) if status == 200 else {}
    e2e = stages.get("end_to_end", {})
    return {
        "placed": count,
        "reached": reached,
        "reach_s": times,
        "end_to_end": {k: e2e.get(k) for k in ("p50", "p99", "count")},
        "stage_p50_ms": {stage: v.get("p50") for stage, v in stages.items()},
    }


def _error_at(states: list[dict], t: float, obj: dict) -> float:
    """How far the end effector was from `obj` at time `t` (the last state received by then)."""
    return ee_error(next((s for s in reversed(states) if s["t"] <= t), None), obj["position"])


def place_robot_side(site: Site, relative: tuple[float, float]) -> dict:
    """An object placed from the robot's namespace (it reaches sim_robot with the link cut)."""
    target = place_target(site.feed.latest["position"], relative)
    cmd = [
        "ip",
        "netns",
        "exec",
        site.robot_ns,
        *_py(
            "-m",
            "bench.joint_watch",
            "--connect",
            site.robot_router,
            "--place",
            ",".join(f"{v:.6f}" for v in target),
        ),
    ]
    # Placing is the gateway's to do (the access rules): the tool presents its identity.
    env = tls_env(dict(os.environ), site.tls_dir, "gateway")
    done = subprocess.run(
        cmd, cwd=PROJECT_ROOT, env=env, capture_output=True, text=True, timeout=30, check=False
    )
    if done.returncode != 0:
        raise RuntimeError(f"placing from the robot side: {done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def run_outage(site: Site, cut_s: float, timeout: float) -> dict:
    """Cut the link, then an object appears on the robot's table (placed from the robot's side):
    through the cut the arm must hold still (sim_robot's watchdog: no targets come), though the
    object is in its camera's view; once the link is back after `cut_s` the loop must drive it
    there by itself, and reach one more object (placed through the gateway) after it."""
    idle_t = time.time()  # the last object was taken away: wait for the watchdog to hold the arm
    while time.time() < idle_t + 5.0 and not (site.feed.latest and site.feed.latest["holding"]):
        time.sleep(0.01)
    cut_t = time.time()
    site.link.cut()
    obj = place_robot_side(site, RELATIVES[1])
    # The object in view for at least a second of the cut, whatever the placement took.
    time.sleep(max(cut_t + cut_s - time.time(), 1.0))
    mend_t = time.time()
    site.link.mend()
    wait_reached(site, obj, mend_t, timeout)
    states = list(site.feed.states)
    result = {
        "cut_s": round(mend_t - cut_t, 2),
        "hold": hold_verdict(states, cut_t, mend_t),
        "resume": resume_verdict(states, mend_t, obj["position"]),
        "error_at_cut_m": _error_at(states, cut_t, obj),
        "error_at_mend_m": _error_at(states, mend_t, obj),
    }
    remove(site, obj)
    time.sleep(0.3)
    result["next"] = run_placements(site, 1, timeout)
    return result


def run_site(
    hosts: Hosts,
    start,
    placements: int,
    ready_timeout: float,
    reach_timeout: float,
    cut_s: float | None,
) -> dict:
    site = start(hosts)
    try:
        wait_ready(site, ready_timeout)
        result = run_placements(site, placements, reach_timeout)
        if cut_s:
            result["outage"] = run_outage(site, cut_s, reach_timeout)
            result["placed"] += 1 + result["outage"]["next"]["placed"]
            result["reached"] += (
                int(result["outage"]["resume"]["reached_after_s"] is not None)
                + result["outage"]["next"]["reached"]
            )
        return result
    finally:
        site.feed.close()


TLS_P50_BUDGET_MS = 0.3
"""Issue 28: the two-host end_to_end p50 on mutual TLS within this of plain TCP's, same run."""


def tls_comparison(plain: dict, tls: dict) -> str:
    """The lines comparing the two-host layout on plain TCP and on mutual TLS (`combine`d)."""
    lines = []
    for stat in ("p50", "p99"):
        a, b = plain["end_to_end"].get(stat), tls["end_to_end"].get(stat)
        if a is None or b is None:
            lines.append(f"end_to_end {stat}: plain {a}, TLS {b}")
            continue
        verdict = ""
        if stat == "p50":
            ok = b - a <= TLS_P50_BUDGET_MS
            verdict = f" (goal: within {TLS_P50_BUDGET_MS} ms: {'yes' if ok else 'NO'})"
        lines.append(
            f"two hosts end_to_end {stat}: plain {a:.2f} ms, mutual TLS {b:.2f} ms, "
            f"TLS - plain {b - a:+.2f} ms{verdict}"
        )
    if plain.get("rounds", 1) > 1:
        per = lambda run: ", ".join(f"{v:.2f}" for v in run.get("round_p50s", []))
        lines.append(f"p50 per round (ms)    plain {per(plain)}; TLS {per(tls)}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--placements", type=int, default=5, help="objects placed one at a time before the cut"
    )
    parser.add_argument("--delay-ms", type=float, default=1.0, help="one-way delay of the link")
    parser.add_argument(
        "--loss", type=float, default=0.005, help="frame loss each way (0.005 = 0.5 %%)"
    )
    parser.add_argument(
        "--cut-s", type=float, default=3.0, help="how long the link is cut (0: no cut)"
    )
    parser.add_argument(
        "--link",
        choices=("auto", "netem", "wire"),
        default="auto",
        help="netem needs sch_netem in the kernel",
    )
    parser.add_argument(
        "--rounds",
        type=int,
        default=1,
        help="one host then two hosts, this many times (medians across rounds)",
    )
    parser.add_argument("--no-one-host", action="store_true", help="skip the one-host run")
    parser.add_argument(
        "--tls",
        choices=("off", "on", "both"),
        default="both",
        help="the two hosts on plain TCP, on mutual TLS with the access rules, or both in turn "
        "each round (default; the p50s compared in the same run)",
    )
    parser.add_argument("--ready-timeout", type=float, default=180.0)
    parser.add_argument("--reach-timeout", type=float, default=15.0)
    parser.add_argument(
        "--out",
        type=Path,
        default=PROJECT_ROOT / "out" / "two_hosts",
        help="logs and data of the run",
    )
    parser.add_argument(
        "--json",
        type=Path,
        default=None,
        help="write the results here too (and the table beside it, .md)",
    )
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    reason = namespaces_permitted()
    if reason:
        print(f"bench.two_hosts: {reason}", file=sys.stderr)
        return 2
    # Both end the run through the same `finally`s (a shell's background job starts with SIGINT ignored).
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    # The gateway listens beyond loopback on the compute host, which it does only with a token.
    token = os.environ.get("PINNBOT_API_TOKEN") or secrets.token_hex(16)
    extra = {"PINNBOT_API_TOKEN": token}
    load_before = os.getloadavg()
    run_dir = args.out / f"pb{os.getpid()}"
    data_dir = run_dir / "data"  # shared by both runs: the second finds the bootstrapped model
    ones, twos, tlss, link_info = [], [], [], {}
    layouts = {"off": [None], "on": [True], "both": [None, True]}[args.tls]
    tls_dir = make_two_host_pki(run_dir / "pki") if True in layouts else None
    try:
        for i in range(args.rounds):
            if not args.no_one_host:
                with Hosts(prefix=f"pb{os.getpid()}o", log_dir=run_dir / f"one_host.{i}") as hosts:
                    ones.append(
                        run_site(
                            hosts,
                            lambda h: start_one_host(h, data_dir, extra, token),
                            args.placements,
                            args.ready_timeout,
                            args.reach_timeout,
                            None,
                        )
                    )
            for tls in layouts:
                name = "two_hosts_tls" if tls else "two_hosts"
                with Hosts(prefix=f"pb{os.getpid()}", log_dir=run_dir / f"{name}.{i}") as hosts:
                    start = lambda h, tls=tls: start_two_hosts(
                        h,
                        data_dir,
                        args.delay_ms,
                        args.loss,
                        args.link,
                        extra,
                        token,
                        tls_dir if tls else None,
                    )
                    (tlss if tls else twos).append(
                        run_site(
                            hosts,
                            start,
                            args.placements,
                            args.ready_timeout,
                            args.reach_timeout,
                            args.cut_s,
                        )
                    )
                    link_info = {
                        "kind": hosts.links[0].kind,
                        "delay_ms": args.delay_ms,
                        "loss": args.loss,
                    }
    except KeyboardInterrupt:
        print("interrupted: everything set up was removed", file=sys.stderr)
        return 130
    except RuntimeError as exc:
        print(f"bench.two_hosts failed: {exc}", file=sys.stderr)
        return 1
    one, two, two_tls = combine(ones), combine(twos), combine(tlss)
    parts = []
    if two:
        parts.append("plain TCP (PINNBOT_ZENOH_INSECURE)\n" + table(one, two, link_info))
    if two_tls:
        parts.append("mutual TLS with the access rules\n" + table(one, two_tls, link_info))
    if two and two_tls:
        parts.append(tls_comparison(two, two_tls))
    text = "\n\n".join(parts)
    print(text)
    problems = [
        *(failures(one, two) if two else []),
        *(f"TLS: {p}" for p in (failures(one, two_tls) if two_tls else [])),
    ]
    if args.json:
        machine_info = machine(load_before)
        args.json.write_text(
            json.dumps(
                {
                    "one_host": one,
                    "two_hosts": two,
                    "two_hosts_tls": two_tls,
                    "rounds": {"one_host": ones, "two_hosts": twos, "two_hosts_tls": tlss},
                    "link": link_info,
                    "failures": problems,
                    "machine": machine_info,
                },
                indent=2,
            )
        )
        args.json.with_suffix(".md").write_text(
            f"# Two hosts (`python -m bench.two_hosts --rounds {args.rounds}`)\n\n{json.dumps(machine_info)}\n\n```\n{text}\n```\n"
            + "".join(f"\nFAIL: {problem}\n" for problem in problems)
        )
    for problem in problems:
        print(f"FAIL: {problem}")
    print(f"logs {run_dir}")
    return 0 if not problems else 1


if __name__ == "__main__":
    sys.exit(main())
