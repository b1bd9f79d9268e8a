"""Every Zenoh key expression pinnbot uses, in one place.

The README's wiring table lists who publishes and who subscribes to each. Functions take the ids
that vary (robot, service, instance, job) so that no other module formats a key by hand.
"""

ROOT = "pinnbot"
DEFAULT_ROBOT = "arm0"


def joint_states(robot: str) -> str:
    """sim_robot → all: `JointState` publications (≥ 100 Hz)."""
    return f"{ROOT}/robots/{robot}/joint_states"


def camera_image(robot: str) -> str:
    """sim_robot → perception: raw image bytes, `ImageHeader` JSON as the attachment."""
    return f"{ROOT}/robots/{robot}/camera/image"


def detections(robot: str) -> str:
    """perception → orchestrator (the loop) and pinn (each cues a rehearsal of the loop's IK
    query, `services.pinn.warm`): `Detection` publications, one per image."""
    return f"{ROOT}/robots/{robot}/detections"


def robot_of(key: str) -> str | None:
    """The robot of a `<root>/robots/<robot>/...` key, None for any other key."""
    parts = key.split("/")
    return parts[2] if len(parts) > 3 and parts[0] == ROOT and parts[1] == "robots" else None


def joint_targets(robot: str) -> str:
    """orchestrator or pinn (the loop's, `IKRequest.publish_target`), the ROS 2 bridge (a
    trajectory's) → sim_robot: `JointTarget` publications."""
    return f"{ROOT}/robots/{robot}/joint_targets"


def scene(robot: str, verb: str = "**") -> str:
    """sim_robot queryable: `scene/place`, `scene/list`, `scene/remove`, `scene/state`,
    `scene/appearance`, and the cell's obstacles: `scene/obstacle_add`, `scene/obstacle_remove`,
    `scene/obstacles`."""
    return f"{ROOT}/robots/{robot}/scene/{verb}"


def description(robot: str = "*") -> str:
    """sim_robot queryable: its `RobotDescription` (all robots' with `*`)."""
    return f"{ROOT}/robots/{robot}/description"


def scene_events(robot: str) -> str:
    """sim_robot → orchestrator: `SceneEvent` publications (an object placed or taken away)."""
    return f"{ROOT}/robots/{robot}/scene_events"


def obstacles(robot: str = "*") -> str:
    """sim_robot → pinn, orchestrator, gateway: the robot's `ObstacleSet` on every change (and
    once at start); the current one is also the scene's `obstacles` verb."""
    return f"{ROOT}/robots/{robot}/obstacles"


def robot_scene_any() -> str:
    return f"{ROOT}/robots/*/scene/**"


def loop(robot: str, verb: str) -> str:
    """orchestrator queryable, read by the gateway: `loop/latency` (`LoopLatencyQuery` →
    `LoopLatency`), `loop/state` (→ `LoopState`), `loop/goal` (`GoalRequest` → `LoopState`)."""
    return f"{ROOT}/robots/{robot}/loop/{verb}"


def held_by(robot: str = "*", holder: str = "*", hold_id: str = "*") -> str:
    """Liveliness token of a driver that holds the robot in the loop's stead (the ROS 2 bridge,
    holder `ros_trajectory`, one token per running FollowJointTrajectory goal, `hold_id` the
    goal's id): while one is present the loop (the orchestrator, and pinn publishing for it)
    publishes no joint targets for the robot.
    A token goes with its session, so a holder that dies releases the robot by itself."""
    return f"{ROOT}/robots/{robot}/held_by/{holder}/{hold_id}"


def parse_held_by(key: str) -> tuple[str, str] | None:
    """(robot, holder) of a `held_by` token's key, None for any other key."""
    parts = key.split("/")  # <root>/robots/<robot>/held_by/<holder>/<hold id>
    if len(parts) != 6 or parts[0] != ROOT or parts[1] != "robots" or parts[3] != "held_by":
        return None
    return parts[2], parts[4]


PINN_IK = f"{ROOT}/pinn/ik"
"""pinn queryable for the control loop: `IKRequest` → `IKResponse`, answered on the receiving thread."""

PINN_IK_API = f"{ROOT}/pinn/ik_api"
"""pinn queryable for everything else (the gateway's `POST /infer`): the same messages, answered
on a worker thread of its own, so that an HTTP batch never holds up the loop's queries."""


def pinn_replica(instance: str, key: str) -> str:
    """The same pinn queryable as `key` (one of the `pinnbot/pinn/...` keys above or below), on
    one replica only: `pinnbot/pinn/replicas/<instance>/<rest>`. A client that chooses its
    replica (the loop: each robot's home replica; the gateway: the replica with fewest robots at
    home) asks here; the shared key is answered by one replica of Zenoh's choosing."""
    prefix = f"{ROOT}/pinn/"
    if not key.startswith(prefix):
        raise ValueError(f"not a pinn key: {key}")
    return f"{ROOT}/pinn/replicas/{instance}/{key[len(prefix) :]}"


def pinn_deployments(robot: str = "*") -> str:
    """pinn → every pinn replica: `DeploymentNotice` publications, one per deploy, so that a
    deployment reaches every replica at once (they share one registry)."""
    return f"{ROOT}/pinn/deployments/{robot}"


def pinn_jobs(verb: str = "**") -> str:
    """pinn queryable: `jobs/submit`, `jobs/status`, `jobs/cancel`."""
    return f"{ROOT}/pinn/jobs/{verb}"


def pinn_job_progress(job_id: str = "*") -> str:
    """pinn → orchestrator: `JobProgress` publications for one job (or all with `*`)."""
    return f"{ROOT}/pinn/jobs/progress/{job_id}"


def pinn_models(verb: str = "**") -> str:
    """pinn queryable: `models/list`, `models/deploy`."""
    return f"{ROOT}/pinn/models/{verb}"


PERCEPTION_LOCATORS = f"{ROOT}/perception/locators"
"""pinn → every perception: `LocatorNotice` publications, one per locator job that made its
locator current; a perception with `locator=cnn` loads it and serves it from then on."""


def perception_locator(robot: str) -> str:
    """perception queryable: its `LocatorState` (the locator it serves)."""
    return f"{ROOT}/robots/{robot}/perception/locator"


def alive(service: str = "*", instance: str = "*") -> str:
    """Liveliness token of every running service."""
    return f"{ROOT}/alive/{service}/{instance}"


def stats(service: str = "*", instance: str = "*") -> str:
    """Queryable of every service: its `ServiceStats` (dropped messages, counters, latencies)."""
    return f"{ROOT}/stats/{service}/{instance}"


SERVICES = ("sim_robot", "perception", "pinn", "orchestrator")
"""The services whose liveliness tokens make the stack ready (the gateway, which asks, is not one)."""
