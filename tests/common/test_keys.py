"""The robot a key belongs to, read back from the key (`keys.robot_of`)."""

from __future__ import annotations

import pytest

from services.common import keys


@pytest.mark.parametrize(
    "key, robot",
    [
        (keys.detections("arm0"), "arm0"),
        (keys.joint_targets("ur-5"), "ur-5"),
        (keys.scene("arm1", "place"), "arm1"),
        (keys.PINN_IK, None),
        ("pinnbot/robots/arm0", None),
        ("other/robots/arm0/detections", None),
    ],
)
def test_the_robot_of_a_robots_key_and_none_for_any_other(key, robot):
    assert keys.robot_of(key) == robot
