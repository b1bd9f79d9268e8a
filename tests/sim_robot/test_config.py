"""Pure tier: settings from the environment, and bad settings named by the field."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from services.perception.config import PerceptionSettings
from services.sim_robot.config import SimRobotSettings


def test_sim_settings_read_their_prefix_and_the_shared_zenoh_env(monkeypatch):
    monkeypatch.setenv("PINNBOT_SIM_ROBOT_ID", "arm3")
    monkeypatch.setenv("PINNBOT_SIM_LINK_LENGTHS", "[0.6, 0.3]")
    monkeypatch.setenv("PINNBOT_SIM_WATCHDOG_S", "0.25")
    monkeypatch.setenv("PINNBOT_SIM_REALTIME", "false")
    monkeypatch.setenv("PINNBOT_ZENOH_CONNECT", "tcp/127.0.0.1:7999")
    s = SimRobotSettings()
    assert (s.robot_id, s.link_lengths, s.watchdog_s, s.realtime) == (
        "arm3",
        [0.6, 0.3],
        0.25,
        False,
    )
    assert s.zenoh_connect == ["tcp/127.0.0.1:7999"]


def test_perception_settings_read_their_prefix(monkeypatch):
    monkeypatch.setenv("PINNBOT_PERCEPTION_HUE_RANGES", "[[100, 130]]")
    monkeypatch.setenv("PINNBOT_PERCEPTION_MIN_AREA_PX", "9")
    s = PerceptionSettings()
    assert s.hue_ranges == [[100, 130]] and s.min_area_px == 9


@pytest.mark.parametrize(
    "overrides,field",
    [
        ({"link_lengths": [0.5]}, "link_lengths"),
        ({"joint_limits": [[1.0, -1.0], [-1.0, 1.0]]}, "joint_limits[0]"),
        ({"kp": [1.0, float("nan")]}, "kp"),
        ({"max_effort": [0.0, 1.0]}, "max_effort"),
        ({"joint_state_rate_hz": 500.0, "sim_dt": 0.004}, "joint_state_rate_hz"),
    ],
)
def test_bad_sim_settings_name_the_field(overrides, field):
    with pytest.raises(ValidationError, match=field.replace("[", r"\[")):
        SimRobotSettings(**overrides)
