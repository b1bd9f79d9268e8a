"""When the control loop moves the arm on an IK answer, and the joint target it then puts on the bus.

One rule for the two places that may publish the loop's target: the orchestrator, from the IK
reply, and pinn itself, before it replies, when the loop's request asks it to
(`IKRequest.publish_target`: the target reaches sim_robot one hop and one wake-up sooner). Both
withhold the same answers, so the arm moves the same way whichever publishes. No Zenoh here.
"""

from __future__ import annotations

from services.common.messages import IKRequest, IKResponse, JointTarget

ERROR = "error"
"""No joint positions in the answer (a refused request, no model)."""
BLOCKED = "blocked"
"""Every way to the pose collides (`reason` `collision`): the selector marks the goal blocked."""
UNREACHED = "unreached"
"""A spatial answer that missed its pose: the solver's best effort may hold the tool anywhere,
so the arm stays on its last target. (The planar arm's unreachable answer is the nearest
reachable point: still worth moving to, until the goal selector gives the goal up.)"""
HELD = "held"
"""Another driver holds the robot (a `keys.held_by` token: a ROS trajectory)."""
OUT_OF_ORDER = "out_of_order"
"""A newer image's target went out first: this one is already out of date."""
UNPUBLISHED = "unpublished"
"""Asked of a pinn that publishes no targets (one without a session: tools, tests)."""


def reachable(answer: IKResponse) -> bool:
    """Whether the answer's first target was reached (an answer without the flag was)."""
    return bool(answer.reachable[0]) if answer.reachable else True


def withheld(request: IKRequest, answer: IKResponse) -> str | None:
    """Why the loop does not move the arm on `answer` (one of the reasons above), None if it does."""
    if not answer.ok or not answer.joint_positions:
        return ERROR
    if not reachable(answer):
        if answer.reason[:1] == ["collision"]:
            return BLOCKED
        if request.poses is not None:
            return UNREACHED
    return None


def joint_target(request: IKRequest, answer: IKResponse, stamp: float) -> JointTarget:
    """The joint target of the request's (first) answer, stamped `stamp` (when it is published)."""
    return JointTarget(
        stamp=stamp,
        trace_id=request.trace_id,
        robot=request.robot,
        position=answer.joint_positions[0],
        model_id=answer.model_id,
        image_stamp=request.image_stamp,
    )
