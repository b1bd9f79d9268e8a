"""Who holds a robot, from the held_by tokens' puts and deletes (`services.common.holds`)."""

from __future__ import annotations

from services.common import keys
from services.common.holds import Holds


def test_a_robot_is_held_while_any_of_its_tokens_is_present():
    holds = Holds()
    first = keys.held_by("arm0", "ros_trajectory", "goal1")
    second = keys.held_by("arm0", "ros_trajectory", "goal2")  # a pre-empting goal, token first
    assert holds.apply(first, True) == ("arm0", "ros_trajectory")
    assert holds.holder("arm0") == "ros_trajectory" and holds.holder("arm1") is None
    holds.apply(second, True)
    holds.apply(first, False)  # the old goal's token goes: the new one still holds
    assert holds.holder("arm0") == "ros_trajectory"
    holds.apply(second, False)
    assert holds.holder("arm0") is None
    holds.apply(second, False)  # a delete seen twice changes nothing
    assert holds.holder("arm0") is None


def test_the_first_holder_is_named_and_other_keys_change_nothing():
    holds = Holds()
    holds.apply(keys.held_by("arm0", "tool", "a"), True)
    holds.apply(keys.held_by("arm0", "ros_trajectory", "b"), True)
    assert holds.holder("arm0") == "tool"
    assert holds.apply(keys.joint_targets("arm0"), True) is None
    assert holds.apply("pinnbot/robots/arm1/held_by/x", True) is None  # no hold id
    assert holds.holder("arm1") is None
