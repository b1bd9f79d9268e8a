"""When the embedded stack is ready, asked of the bus: every service's liveliness token (each
robot's and each pinn replica's), a deployed model for each robot that fits it, and the gateway
answering /healthz.

Apart from `stack` because it is the part that speaks to the services (Zenoh queries, HTTP),
where `stack` starts and stops processes; `EmbeddedStack.missing` and `wait_ready` ask it.
"""

from __future__ import annotations

import urllib.error
import urllib.request

from services.common import keys
from services.stack.robots import PER_ROBOT, RobotSpec, process_name


def missing(
    session,
    *,
    services: tuple[str, ...],
    robots: list[RobotSpec] | None,
    robot: str,
    pinn_replicas: int,
    base_url: str,
) -> list[str]:
    """What keeps the stack from being ready (empty when ready), asked over `session`."""
    present, instances = set(), set()
    for reply in session.liveliness().get(keys.alive(), timeout=1.0):
        if reply.ok is not None:
            parts = str(reply.ok.key_expr).split("/")
            if len(parts) >= 4:
                present.add(parts[2])
                instances.add((parts[2], "/".join(parts[3:])))
    absent = [f"{name} liveliness" for name in services if name not in present]
    if robots:
        absent += [
            f"{process_name(name, r.robot_id)} liveliness"
            for name in services
            if name in PER_ROBOT
            for r in robots
            if name in present and (name, r.robot_id) not in instances
        ]
    if pinn_replicas > 1:
        absent += [
            f"pinn replica {i} liveliness"
            for i in range(pinn_replicas)
            if ("pinn", str(i)) not in instances
        ]
    if "pinn" in present:
        absent += models_missing(session, robots, robot)
    if "gateway" in services and "gateway" in present:
        try:
            with urllib.request.urlopen(f"{base_url}/healthz", timeout=1.0) as response:
                if response.status != 200:
                    absent.append(f"gateway /healthz ({response.status})")
        except (urllib.error.URLError, OSError) as exc:
            absent.append(f"gateway /healthz ({exc})")
    return absent


def models_missing(session, robots: list[RobotSpec] | None, robot: str) -> list[str]:
    """Each robot without a deployed model, or (several robots) without one that fits it."""
    import zenoh

    from services.common.messages import ModelList, RobotDescription
    from services.common.robots import misfit

    listing = ModelList()
    for reply in session.get(keys.pinn_models("list"), timeout=2.0):
        if reply.ok is not None:
            try:
                listing = ModelList.model_validate_json(reply.ok.payload.to_bytes())
            except ValueError:
                pass
    robot_ids = [r.robot_id for r in robots] if robots else [robot]
    descriptions = {}
    if robots:
        for reply in session.get(
            keys.description("*"),
            timeout=1.0,
            target=zenoh.QueryTarget.ALL,
            consolidation=zenoh.ConsolidationMode.NONE,
        ):
            if reply.ok is not None:
                try:
                    d = RobotDescription.model_validate_json(reply.ok.payload.to_bytes())
                    descriptions[d.robot] = d
                except ValueError:
                    pass
    infos = {m.model_id: m for m in listing.models}
    absent = []
    for robot_id in robot_ids:
        model_id = listing.deployed.get(robot_id)
        if not model_id:
            absent.append(f"a model deployed for {robot_id}")
        elif robots and (robot_id not in descriptions or model_id not in infos):
            absent.append(f"the description of {robot_id} and its model")
        elif robots and misfit(infos[model_id].robot, descriptions[robot_id]) is not None:
            absent.append(f"a model that fits {robot_id}")
    return absent
