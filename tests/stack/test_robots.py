"""The stack's robots, pure: `ID=ARM[:L1,L2]` parsing with clear errors, each process's environment."""

import json

import pytest

from services.orchestrator.config import OrchestratorSettings
from services.perception.config import PerceptionSettings
from services.sim_robot.config import SimRobotSettings
from services.stack.robots import RobotSpec, parse_robot, parse_robots, robot_env, robots_env
from services.stack.stack import EmbeddedStack


def test_parse_the_issue_example():
    robots = parse_robots(["arm0=planar2r arm1=planar2r:0.3,0.25 arm2=kuka_iiwa"])
    assert robots == [RobotSpec("arm0"), RobotSpec("arm1", "planar2r", (0.3, 0.25)), RobotSpec("arm2", "kuka_iiwa")]
    assert parse_robots(["a=franka_panda", "b=planar2r"]) == [RobotSpec("a", "franka_panda"), RobotSpec("b")]
    assert str(robots[1]) == "arm1=planar2r:0.3,0.25"


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("arm1", "expected ID=ARM"),
        ("arm 1=planar2r", "expected ID=ARM"),  # split on the space: "arm" has no '='
        ("a/b=planar2r", "id 'a/b'"),
        ("arm1=ur5", "unknown arm 'ur5'"),
        ("arm1=kuka_iiwa:0.3,0.2", "planar2r only"),
        ("arm1=planar2r:0.3", "two lengths"),
        ("arm1=planar2r:0.3,x", "two numbers"),
        ("arm1=planar2r:0.3,0", "two lengths"),
        ("arm1=planar2r:0.3,nan", "two lengths"),
    ],
)
def test_bad_robots_are_named(text, says):
    with pytest.raises(ValueError, match="robot") as err:
        parse_robots([text])
    assert says in str(err.value)


def test_a_robot_given_twice_is_refused():
    with pytest.raises(ValueError, match="'arm0' is given twice"):
        parse_robots(["arm0=planar2r", "arm0=kuka_iiwa"])


def test_each_service_reads_its_robot_from_the_environment(monkeypatch):
    robots = parse_robots(["arm0=planar2r arm1=planar2r:0.3,0.25"])
    for key, value in {**robot_env(robots[1])}.items():
        monkeypatch.setenv(key, value)
    sim, perception = SimRobotSettings(), PerceptionSettings()
    assert (sim.robot_id, sim.arm, sim.link_lengths, sim.instance) == ("arm1", "planar2r", [0.3, 0.25], "arm1")
    assert (perception.robot_id, perception.instance) == ("arm1", "arm1")
    for key, value in robots_env(robots).items():
        monkeypatch.setenv(key, value)
    assert OrchestratorSettings().robots == ["arm0", "arm1"]
    assert json.loads(robot_env(parse_robot("x=planar2r:0.5,0.45"))["PINNBOT_SIM_LINK_LENGTHS"]) == [0.5, 0.45]


def test_a_stack_of_several_robots_runs_one_sim_and_perception_each(tmp_path):
    stack = EmbeddedStack(router_port=1, http_port=2, data_dir=tmp_path, robots=parse_robots(["arm0=planar2r arm1=kuka_iiwa"]))
    assert stack.process_names == [
        "router", "pinn", "sim_robot.arm0", "sim_robot.arm1", "perception.arm0", "perception.arm1", "orchestrator", "gateway",
    ]
    assert stack._proc("sim_robot") is stack._proc("sim_robot.arm0")  # the plain name is the first robot's
    env = stack._proc("sim_robot.arm1").env
    assert (env["PINNBOT_SIM_ROBOT_ID"], env["PINNBOT_SIM_ARM"], env["PINNBOT_INSTANCE"]) == ("arm1", "kuka_iiwa", "arm1")
    assert stack._proc("gateway").env["PINNBOT_GATEWAY_ROBOTS"] == "arm0,arm1"
    assert stack._proc("orchestrator").env["PINNBOT_ORCHESTRATOR_ROBOTS"] == "arm0,arm1"
    single = EmbeddedStack(router_port=1, http_port=2, data_dir=tmp_path)
    assert single.process_names == ["router", "pinn", "sim_robot", "perception", "orchestrator", "gateway"]
