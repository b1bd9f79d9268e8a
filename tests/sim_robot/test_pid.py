"""Pure tier: the joint controller on its own (no PyBullet)."""

import math

import numpy as np
import pytest

from services.sim_robot.pid import JointPID, PIDGains, SetpointShaper, resolve_target

LIMITS = (np.array([-math.pi, -math.pi]), np.array([math.pi, math.pi]))


def gains(**overrides) -> PIDGains:
    base = {
        "kp": (400.0, 60.0),
        "ki": (1000.0, 150.0),
        "kd": (25.0, 3.0),
        "max_velocity": (4.0, 4.0),
        "max_acceleration": (30.0, 30.0),
        "max_effort": (40.0, 15.0),
    }
    return PIDGains(**{**base, **overrides})


def test_target_resolution_is_wrap_aware_inside_the_limits():
    lower, upper = LIMITS
    # 3.5 rad is −2.78 rad: the equivalent inside ±π is tracked, not a clamp to π.
    assert resolve_target([3.5, -3.5], [0.0, 0.0], lower, upper) == pytest.approx(
        [3.5 - 2 * math.pi, -3.5 + 2 * math.pi]
    )
    # From 3.0 to −3.0 the short way (+0.28 rad) would cross the +π limit: the long way is taken.
    assert resolve_target([-3.0, 0.1], [3.0, 0.0], lower, upper) == pytest.approx([-3.0, 0.1])
    # A joint that may turn more than once goes the short way.
    wide = (np.array([-2 * math.pi, -math.pi]), np.array([2 * math.pi, math.pi]))
    assert resolve_target([-3.0, 0.0], [3.0, 0.0], *wide) == pytest.approx(
        [-3.0 + 2 * math.pi, 0.0]
    )


def test_target_without_an_equivalent_inside_the_limits_clamps_to_the_nearer_limit():
    lower, upper = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    assert resolve_target([2.0, -1.8], [0.0, 0.0], lower, upper) == pytest.approx([1.0, -1.0])


def test_shaper_respects_velocity_and_acceleration_limits_and_stops_at_the_goal():
    dt = 1 / 400
    shaper = SetpointShaper(np.array([2.0, 1.0]), np.array([10.0, 5.0]))
    shaper.reset(np.zeros(2))
    goal = np.array([1.5, -0.7])
    a_dt = np.array([10.0, 5.0]) * dt
    previous_v = np.zeros(2)
    for _ in range(2000):
        r, v = shaper.update(goal, dt)
        assert np.all(np.abs(v) <= np.array([2.0, 1.0]) + 1e-12)
        arriving = (v == 0.0) & (previous_v != 0.0)
        # On the arrival step the last sliver of speed (under 2·a·dt) is dropped at once.
        assert np.all(np.abs(v - previous_v) <= np.where(arriving, 2.0, 1.0) * a_dt + 1e-9)
        previous_v = v.copy()
    assert r == pytest.approx(goal) and v == pytest.approx([0.0, 0.0])


def test_effort_is_clamped_and_the_integral_does_not_wind_up_while_saturated():
    # Small effort limits: Kp·e alone saturates for an error (5 mrad) inside the integral zone.
    pid = JointPID(gains(max_effort=(0.5, 0.2)), *LIMITS)
    pid.reset(np.zeros(2))
    pid.set_target(np.array([0.005, -0.005]), np.zeros(2))
    for _ in range(4000):  # 10 s with the joint held at 0 by something
        effort = pid.update(np.zeros(2), np.zeros(2), 1 / 400)
        assert np.all(np.abs(effort) <= np.array([0.5, 0.2]) + 1e-12)
    assert effort == pytest.approx([0.5, -0.2])
    assert pid.integral == pytest.approx([0.0, 0.0])


def test_integral_stays_empty_while_the_error_is_large():
    pid = JointPID(gains(), *LIMITS)
    pid.reset(np.zeros(2))
    pid.set_target(np.array([0.5, 0.5]), np.zeros(2))
    for _ in range(4000):
        pid.update(np.zeros(2), np.zeros(2), 1 / 400)
    assert pid.integral == pytest.approx([0.0, 0.0])


def test_integral_is_bounded_to_a_fraction_of_the_effort_limit():
    pid = JointPID(gains(kp=(1.0, 1.0), kd=(0.0, 0.0)), *LIMITS)
    pid.reset(np.zeros(2))
    pid.set_target(np.array([0.005, 0.005]), np.zeros(2))
    for _ in range(4000):
        pid.update(np.zeros(2), np.zeros(2), 1 / 400)
    ki = np.array([1000.0, 150.0])
    assert ki * pid.integral == pytest.approx(0.3 * np.array([40.0, 15.0]))


def test_no_torque_speeds_up_a_joint_beyond_its_velocity_limit():
    pid = JointPID(gains(), *LIMITS)
    pid.reset(np.zeros(2))
    pid.set_target(np.array([3.0, -3.0]), np.zeros(2))
    effort = pid.update(np.zeros(2), np.array([4.5, -4.5]), 1 / 400)
    assert effort[0] <= 0.0 and effort[1] >= 0.0


def test_gains_are_validated_with_the_field_named():
    with pytest.raises(ValueError, match="kd has 1 values"):
        gains(kd=(1.0,))
    with pytest.raises(ValueError, match="max_effort"):
        gains(max_effort=(0.0, 1.0))
