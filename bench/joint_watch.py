"""The robot's joint states as JSON lines on stdout: `python -m bench.joint_watch --connect E`.

`bench.two_hosts` runs it in the robot's namespace (`ip netns exec`), so that the arm is watched
from its own side of the link, through a cut too. One line per JointState:
`{"t": <receive time, s>, "stamp": ..., "position": [...], "end_effector": [...], "holding": ...}`.

`--place X,Y` instead places one object on the robot's table from the robot's side (sim_robot's
`scene/place` queryable), prints the placed object's JSON and exits: an object that appears while
the link to the compute host is cut.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from services.common import keys
from services.common.bus import open_session
from services.common.messages import JointState
from services.common.runtime import stop_event_on_signals
from services.common.settings import ServiceSettings


def place(connect: str, robot: str, position: list[float]) -> int:
    with open_session(ServiceSettings(zenoh_mode="client", zenoh_connect=[connect])) as session:
        for reply in session.get(
            keys.scene(robot, "place"),
            payload=json.dumps({"position": position}).encode(),
            timeout=5.0,
        ):
            if reply.ok is not None:
                print(reply.ok.payload.to_bytes().decode(), flush=True)
                return 0
            print(reply.err.payload.to_bytes().decode(), file=sys.stderr)
    return 1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--connect", required=True, help="the router to connect to, e.g. tcp/10.77.0.1:7447"
    )
    parser.add_argument("--robot", default=keys.DEFAULT_ROBOT)
    parser.add_argument(
        "--place", default=None, metavar="X,Y", help="place an object at world (x, y) m and exit"
    )
    args = parser.parse_args(argv)
    if args.place:
        return place(args.connect, args.robot, [float(v) for v in args.place.split(",")])
    stop = stop_event_on_signals()

    def on_state(sample) -> None:
        try:
            state = JointState.model_validate_json(sample.payload.to_bytes())
        except ValueError:
            return
        line = {
            "t": time.time(),
            "stamp": state.stamp,
            "position": state.position,
            "end_effector": state.end_effector,
            "holding": state.holding,
        }
        sys.stdout.write(json.dumps(line) + "\n")
        sys.stdout.flush()

    with open_session(
        ServiceSettings(zenoh_mode="client", zenoh_connect=[args.connect])
    ) as session:
        session.declare_subscriber(keys.joint_states(args.robot), on_state)
        print(json.dumps({"ready": True}), flush=True)
        stop.wait()
    return 0


if __name__ == "__main__":
    sys.exit(main())
