"""When pinn rehearses the loop's IK query (`services.pinn.warm`): on a detection of a robot the
loop has been asking about, with that robot's last request, if its solve was cheap."""

from __future__ import annotations

from services.pinn.warm import CUE_RECENT_S, STILL_WARM_S, LoopWarmer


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
    now[0] = 10.063
    warmer.cue("arm0")  # the latest request is the one rehearsed
    now[0] = 10.033 + CUE_RECENT_S + 0.01
    warmer.cue("arm0")  # the loop stopped asking (the object left the view)
    assert rehearse.calls == [b"q1", b"q2"]
    assert warmer.rehearsals == 2


def test_no_rehearsal_while_queries_come_close_enough_to_keep_the_path_warm():
    rehearse = Recorder()
    now = [1.0]
    warmer = LoopWarmer(rehearse, clock=lambda: now[0])
    for n in range(10):  # a client at 1 kHz: a detection always finds a query under 1 ms old
        now[0] = 1.0 + n * 0.001
        warmer.arrived("arm0", b"q%d" % n, at=now[0], solve_ms=0.1)
        now[0] += 0.0005
        warmer.cue("arm0")
    assert rehearse.calls == []
    now[0] += STILL_WARM_S  # the queries paused: cold again, rehearsed
    warmer.cue("arm0")
    assert rehearse.calls == [b"q9"]


def test_a_request_whose_solve_was_not_cheap_or_that_failed_is_not_rehearsed():
    rehearse = Recorder()
    now = [5.03]
    warmer = LoopWarmer(rehearse, max_solve_ms=0.5, clock=lambda: now[0])
    warmer.arrived("arm0", b"slow", at=5.0, solve_ms=3.0)
    warmer.cue("arm0")
    warmer.arrived("arm0", b"refused", at=5.0, solve_ms=None)
    warmer.cue("arm0")
    assert rehearse.calls == []
    warmer.arrived("arm0", b"cheap", at=5.0, solve_ms=0.1)  # the same moment, a cheap one
    warmer.cue("arm0")
    assert rehearse.calls == [b"cheap"]


def test_a_rehearsal_that_raises_does_not_reach_the_caller():
    def broken(raw: bytes) -> None:
        raise ValueError("the model was undeployed meanwhile")

    warmer = LoopWarmer(broken, clock=lambda: 1.03)
    warmer.arrived("arm0", b"q", at=1.0, solve_ms=0.1)
    warmer.cue("arm0")  # no exception
    assert warmer.rehearsals == 1
