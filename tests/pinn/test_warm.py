"""When pinn rehearses the loop's IK query (`services.pinn.warm`): on a detection of a robot the
loop has been asking about, with that robot's last request, if its solve was cheap."""

from __future__ import annotations

from services.pinn.warm import CUE_RECENT_S, LoopWarmer


class Recorder:
    def __init__(self) -> None:
        self.calls: list[bytes] = []

    def __call__(self, raw: bytes) -> None:
        self.calls.append(raw)


def test_a_detection_cues_a_rehearsal_only_while_the_loop_asks_about_its_robot():
    rehearse = Recorder()
    now = [10.0]
    warmer = LoopWarmer(rehearse, max_solve_ms=0.5, clock=lambda: now[0])
    warmer.cue("arm0")  # no query seen yet
    warmer.arrived("arm0", b"q1", at=10.0, solve_ms=0.1)
    now[0] = 10.030
    warmer.cue("arm0")  # the loop asked 30 ms ago: rehearsed at once, on this thread
    assert rehearse.calls == [b"q1"]
    warmer.cue("arm1")  # a robot the loop does not ask about
    warmer.arrived("arm0", b"q2", at=10.033, solve_ms=0.1)
    warmer.cue("arm0")  # the latest request is the one rehearsed
    now[0] = 10.033 + CUE_RECENT_S + 0.01
    warmer.cue("arm0")  # the loop stopped asking (the object left the view)
    assert rehearse.calls == [b"q1", b"q2"]
    assert warmer.rehearsals == 2


def test_a_request_whose_solve_was_not_cheap_or_that_failed_is_not_rehearsed():
    rehearse = Recorder()
    now = [5.0]
    warmer = LoopWarmer(rehearse, max_solve_ms=0.5, clock=lambda: now[0])
    warmer.arrived("arm0", b"slow", at=5.0, solve_ms=3.0)
    warmer.cue("arm0")
    warmer.arrived("arm0", b"refused", at=5.0, solve_ms=None)
    warmer.cue("arm0")
    assert rehearse.calls == []


def test_a_rehearsal_that_raises_does_not_reach_the_caller():
    def broken(raw: bytes) -> None:
        raise ValueError("the model was undeployed meanwhile")

    warmer = LoopWarmer(broken, clock=lambda: 1.0)
    warmer.arrived("arm0", b"q", at=1.0, solve_ms=0.1)
    warmer.cue("arm0")  # no exception
    assert warmer.rehearsals == 1
