"""The goal selection policy, pure: which object the loop goes for when it sees several."""

from __future__ import annotations

import itertools

import numpy as np

from services.orchestrator.goals import GoalSelector, GoalSettings

DT = 1 / 30  # one camera frame


def run_arm(
    selector: GoalSelector,
    objects,
    view=(0.0, 0.0),
    frames: int = 200,
    noise_m: float = 0.0,
    seed: int = 0,
    t0: float = 0.0,
    step_m: float = 0.02,
):
    """Frames of an arm whose view centre moves up to `step_m` per frame toward the chosen target;
    (the target of each frame, the final view centre, the time after the last frame)."""
    rng = np.random.default_rng(seed)
    view = np.asarray(view, dtype=float)
    chosen = []
    t = t0
    for _ in range(frames):
        seen = [tuple(np.asarray(o) + rng.normal(0.0, noise_m, 2)) for o in objects]
        target = selector.choose(seen, tuple(view), t)
        chosen.append(target)
        if target is not None:
            delta = np.asarray(target) - view
            dist = np.linalg.norm(delta)
            view = view + (delta if dist <= step_m else delta / dist * step_m)
        t += DT
    return chosen, tuple(view), t


def nearest_object(target, objects) -> int | None:
    if target is None:
        return None
    return int(np.argmin([np.hypot(target[0] - o[0], target[1] - o[1]) for o in objects]))


def test_it_keeps_its_goal_through_detection_noise_when_two_objects_are_nearly_alike():
    selector = GoalSelector()
    objects = [(0.04, 0.0), (-0.04, 0.0)]  # 4 cm either side of the view centre
    chosen, _, _ = run_arm(
        selector, objects, frames=60, noise_m=0.002, step_m=0.0
    )  # the arm does not move
    picks = {nearest_object(t, objects) for t in chosen}
    assert len(picks) == 1, "switched between the two objects"


def test_it_reaches_holds_then_goes_to_the_next_and_never_returns():
    selector = GoalSelector(GoalSettings(hold_s=0.25))
    objects = [(0.05, 0.0), (-0.06, 0.02)]
    chosen, view, _ = run_arm(selector, objects, frames=120, noise_m=0.0005)
    order = [nearest_object(t, objects) for t in chosen if t is not None]
    # First the nearer, then the other; once there, nothing else to do.
    firsts = [order[0]] + [b for a, b in itertools.pairwise(order) if a != b]
    assert firsts == [0, 1], firsts
    # Nothing left: it stays on the last one (centred on it, following it if it moves).
    assert selector.reached == 2 and nearest_object(chosen[-1], objects) == 1
    assert selector.snapshot().goal.status == "done"
    assert np.hypot(view[0] - objects[1][0], view[1] - objects[1][1]) < 0.002


def test_five_objects_in_view_are_each_reached_once_nearest_first():
    selector = GoalSelector()
    objects = [(0.03, 0.0), (0.09, 0.04), (-0.05, 0.05), (-0.08, -0.06), (0.06, -0.08)]
    chosen, _, _ = run_arm(selector, objects, frames=400, noise_m=0.0005)
    visits = [nearest_object(t, objects) for t in chosen if t is not None]
    sequence = [visits[0]] + [b for a, b in itertools.pairwise(visits) if a != b]
    assert sorted(sequence) == [0, 1, 2, 3, 4], sequence  # each once: no return to one done
    assert sequence[0] == 0  # the nearest to where the camera looked first
    assert selector.reached == 5 and selector.snapshot().goal.status == "done"


def test_an_unreachable_object_is_reported_and_skipped():
    selector = GoalSelector(GoalSettings(unreachable_after=3))
    far, near = (2.0, 0.0), (0.08, 0.0)
    target = selector.choose([far], (1.5, 0.0), 0.0)
    assert target == far
    for i in range(3):
        selector.report_reachable(far, False)
        target = selector.choose([far, near], (1.5, 0.0), (i + 1) * DT)
    assert target == near
    snap = selector.snapshot()
    assert snap.unreachable == [far] and snap.skipped == 1


def test_a_done_object_taken_away_is_forgotten_and_a_new_one_there_is_a_goal():
    selector = GoalSelector(GoalSettings(forget_after_s=0.5))
    spot = (0.02, 0.0)
    _, view, t = run_arm(selector, [spot], frames=40)
    assert selector.snapshot().done == [spot] and selector.reached == 1
    assert (
        selector.choose([spot], view, t) == spot and selector.snapshot().goal.status == "done"
    )  # stays on it
    _, view, t = run_arm(selector, [], view=view, frames=20, t0=t)  # taken away (in view, unseen)
    assert selector.snapshot().done == []
    assert selector.choose([spot], view, t) == spot  # placed again: a new goal
    assert selector.snapshot().goal.status != "done"
    run_arm(selector, [spot], view=view, frames=20, t0=t + DT)
    assert selector.reached == 2


def test_a_chosen_goal_is_driven_to_before_the_camera_sees_it_then_tracked():
    selector = GoalSelector()
    selector.request((0.3, 0.1), "obj-7", now=0.0)
    assert selector.choose([(0.02, 0.0)], (0.0, 0.0), DT) == (0.3, 0.1)  # not the nearest one
    assert selector.snapshot().goal.requested and selector.snapshot().goal.object_id == "obj-7"
    seen = (0.302, 0.099)
    assert selector.choose([seen, (0.02, 0.0)], (0.25, 0.1), 2 * DT) == seen
    selector.clear_request()
    assert selector.snapshot().goal is None


def test_a_goal_not_seen_for_a_while_is_given_up():
    selector = GoalSelector(GoalSettings(lost_after_s=1.0))
    assert selector.choose([(0.05, 0.0)], (0.0, 0.0), 0.0) == (0.05, 0.0)
    assert selector.choose([], (0.01, 0.0), 0.5) == (
        0.05,
        0.0,
    )  # a missed frame or two: still the goal
    assert selector.choose([], (0.01, 0.0), 1.2) is None


def test_an_object_the_world_model_says_was_taken_away_is_forgotten_at_once():
    selector = GoalSelector()
    spot = (0.02, 0.0)
    _, view, t = run_arm(selector, [spot], frames=40)
    assert selector.snapshot().done == [spot]
    # Taken away and a new one put (nearly) in its place within one frame: the camera cannot tell.
    selector.forget_near(spot)
    again = (0.021, 0.001)
    assert selector.choose([again], view, t) == again and selector.snapshot().goal.status != "done"


def test_an_object_taken_away_while_it_is_held_is_not_counted_reached():
    selector = GoalSelector(GoalSettings(hold_s=1.0))
    spot = (0.02, 0.0)
    _, view, t = run_arm(selector, [spot], frames=5)  # over it, holding, not yet reached
    assert selector.snapshot().goal is not None and selector.snapshot().done == []
    selector.forget_near(spot)
    _, _, t = run_arm(selector, [], view=view, frames=60, t0=t)  # longer than hold_s, nothing seen
    assert selector.snapshot().done == [] and selector.reached == 0


def test_a_new_world_forgets_everything_remembered():
    selector = GoalSelector()
    spot = (0.02, 0.0)
    chosen = []
    for i in range(40):
        chosen.append(
            selector.choose([spot], spot if i > 3 else (0.0, 0.0), i * DT, world="arm0-aaaa")
        )
    assert selector.snapshot().done == [spot]
    # sim_robot started again: an object at the same spot is a new one.
    assert selector.choose([spot], spot, 2.0, world="arm0-bbbb") == spot
    assert selector.snapshot().done == [] and selector.snapshot().goal.status != "done"
