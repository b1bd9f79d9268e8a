"""The stack's robots, pure: `ID=ARM[:L1,L2]` parsing with clear errors, each process's environment."""

import json
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from services.kinematics import arms
from services.orchestrator.config import OrchestratorSettings
from services.perception.config import PerceptionSettings
from services.sim_robot.config import SimRobotSettings
from services.sim_robot.spatial_world import SpatialArmWorld
from services.stack.robots import RobotSpec, parse_robot, parse_robots, robot_env, robots_env
from services.stack.stack import EmbeddedStack

ROOT = Path(__file__).resolve().parents[2]


def test_parse_the_issue_example():
    robots = parse_robots(["arm0=planar2r arm1=planar2r:0.3,0.25 arm2=kuka_iiwa"])
    assert robots == [
        RobotSpec("arm0"),
        RobotSpec("arm1", "planar2r", (0.3, 0.25)),
        RobotSpec("arm2", "kuka_iiwa"),
    ]
    assert parse_robots(["a=franka_panda", "b=planar2r"]) == [
        RobotSpec("a", "franka_panda"),
        RobotSpec("b"),
    ]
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
    assert (sim.robot_id, sim.arm, sim.link_lengths, sim.instance) == (
        "arm1",
        "planar2r",
        [0.3, 0.25],
        "arm1",
    )
    assert (perception.robot_id, perception.instance) == ("arm1", "arm1")
    for key, value in robots_env(robots).items():
        monkeypatch.setenv(key, value)
    assert OrchestratorSettings().robots == ["arm0", "arm1"]
    assert json.loads(
        robot_env(parse_robot("x=planar2r:0.5,0.45"))["PINNBOT_SIM_LINK_LENGTHS"]
    ) == [0.5, 0.45]


def test_a_stack_of_several_robots_runs_one_sim_and_perception_each(tmp_path):
    stack = EmbeddedStack(
        router_port=1,
        http_port=2,
        data_dir=tmp_path,
        robots=parse_robots(["arm0=planar2r arm1=kuka_iiwa"]),
    )
    assert stack.process_names == [
        "router",
        "pinn",
        "sim_robot.arm0",
        "sim_robot.arm1",
        "perception.arm0",
        "perception.arm1",
        "orchestrator",
        "gateway",
    ]
    assert stack._proc("sim_robot") is stack._proc(
        "sim_robot.arm0"
    )  # the plain name is the first robot's
    env = stack._proc("sim_robot.arm1").env
    assert (env["PINNBOT_SIM_ROBOT_ID"], env["PINNBOT_SIM_ARM"], env["PINNBOT_INSTANCE"]) == (
        "arm1",
        "kuka_iiwa",
        "arm1",
    )
    assert stack._proc("gateway").env["PINNBOT_GATEWAY_ROBOTS"] == "arm0,arm1"
    assert stack._proc("orchestrator").env["PINNBOT_ORCHESTRATOR_ROBOTS"] == "arm0,arm1"
    single = EmbeddedStack(router_port=1, http_port=2, data_dir=tmp_path)
    assert single.process_names == [
        "router",
        "pinn",
        "sim_robot",
        "perception",
        "orchestrator",
        "gateway",
    ]


# ---------------------------------------------------------------- a user's arm from its URDF

SIX_AXIS_RELATIVE = "tests/data/arms/six_axis_arm.urdf"
XACRO = """<?xml version="1.0"?>
<robot name="reacher" xmlns:xacro="http://www.ros.org/wiki/xacro">
  <xacro:arg name="reach" default="0.3"/>
  <link name="base_link"/>
  <link name="link1"/>
  <link name="tool0"/>
  <joint name="pan" type="revolute">
    <parent link="base_link"/><child link="link1"/><origin xyz="0 0 0.1"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" velocity="1" effort="10"/>
  </joint>
  <joint name="lift" type="revolute">
    <parent link="link1"/><child link="tool0"/><origin xyz="0 0 $(arg reach)"/>
    <axis xyz="0 1 0"/><limit lower="-2" upper="2" velocity="1" effort="10"/>
  </joint>
</robot>
"""


@pytest.fixture
def in_repo(monkeypatch):
    """Relative paths as `make up` gives them, from the repository; no xacro args from outside."""
    monkeypatch.chdir(ROOT)
    for name in (
        "PINNBOT_SIM_XACRO_ARGS",
        "PINNBOT_SIM_CAMERA_OFFSET_M",
        "PINNBOT_URDF_PACKAGE_PATH",
        "ROS_PACKAGE_PATH",
    ):
        monkeypatch.delenv(name, raising=False)
    return monkeypatch


def malformed(tmp_path) -> Path:
    """The six-axis arm with NaN in the elbow's origin."""
    text = (ROOT / SIX_AXIS_RELATIVE).read_text()
    assert text.count('xyz="0 -0.1197 0.425"') == 1
    path = tmp_path / "malformed.urdf"
    path.write_text(text.replace('xyz="0 -0.1197 0.425"', 'xyz="0 nan 0.425"'))
    return path


def test_a_urdf_robot_is_its_file_tip_and_the_key_sim_robot_computes(in_repo):
    robot = parse_robot(f"ur={SIX_AXIS_RELATIVE}:tool0")
    assert robot.robot_id == "ur"
    assert robot.urdf == str(ROOT / SIX_AXIS_RELATIVE) and Path(robot.urdf).is_absolute()
    assert robot.tip_link == "tool0" and robot.xacro_args == "" and robot.link_lengths is None
    assert re.fullmatch(r"urdf-[0-9a-f]{12}", robot.arm)
    with SpatialArmWorld(
        SimRobotSettings(urdf=robot.urdf, tip_link=robot.tip_link, watchdog_s=0)
    ) as world:
        assert world.arm_name == robot.arm
    assert str(robot) == f"ur={robot.urdf}:tool0"
    assert parse_robot(str(robot)) == robot


def test_the_key_follows_sim_robots_camera_offset(in_repo):
    """sim_robot mounts the camera PINNBOT_SIM_CAMERA_OFFSET_M beyond the tip (it inherits the
    launcher's environment): the launcher's key for the robot is the one sim_robot will compute."""
    default = parse_robot(f"ur={SIX_AXIS_RELATIVE}:tool0").arm
    in_repo.setenv("PINNBOT_SIM_CAMERA_OFFSET_M", "0.08")
    robot = parse_robot(f"ur={SIX_AXIS_RELATIVE}:tool0")
    assert robot.arm != default
    settings = SimRobotSettings(urdf=robot.urdf, tip_link=robot.tip_link, watchdog_s=0)
    assert settings.camera_offset_m == 0.08
    with SpatialArmWorld(settings) as world:
        assert world.arm_name == robot.arm


def test_a_urdf_robot_without_its_tip_lists_the_leaves(in_repo):
    with pytest.raises(ValueError) as refused:
        parse_robot(f"ur={SIX_AXIS_RELATIVE}")
    message = str(refused.value)
    assert message.startswith(f"robot 'ur={SIX_AXIS_RELATIVE}': ")
    assert "2 leaf links (ee_link, tool0)" in message and "no tip was given" in message


def test_a_tip_that_is_not_a_link_is_named(in_repo):
    with pytest.raises(ValueError, match="tip: link 'flange' is not in the URDF"):
        parse_robot(f"ur={SIX_AXIS_RELATIVE}:flange")


def test_a_missing_urdf_file_is_named(tmp_path, in_repo):
    with pytest.raises(ValueError, match=f"no URDF file at {tmp_path / 'absent.urdf'}"):
        parse_robot(f"ur={tmp_path / 'absent.urdf'}:tool0")


def test_a_malformed_urdf_is_refused_naming_the_joint(tmp_path, in_repo):
    path = malformed(tmp_path)
    with pytest.raises(ValueError) as refused:
        parse_robot(f"bad={path}:tool0")
    assert "joint 'elbow_joint'" in str(refused.value) and "origin xyz" in str(refused.value)


def test_a_urdf_robots_environment_names_its_file_and_tip(in_repo):
    robot = parse_robot(f"ur={SIX_AXIS_RELATIVE}:tool0")
    env = robot_env(robot)
    assert env["PINNBOT_SIM_URDF"] == robot.urdf and env["PINNBOT_SIM_TIP_LINK"] == "tool0"
    assert env["PINNBOT_SIM_XACRO_ARGS"] == "" and env["PINNBOT_SIM_ARM"] == robot.arm
    assert "PINNBOT_SIM_LINK_LENGTHS" not in env
    for key, value in env.items():
        in_repo.setenv(key, value)
    sim = SimRobotSettings()
    assert (sim.robot_id, sim.arm, sim.urdf, sim.tip_link) == ("ur", robot.arm, robot.urdf, "tool0")
    assert robots_env([robot])["PINNBOT_PINN_ARM"] == robot.arm


def test_xacro_args_after_the_path_are_parsed_and_applied(tmp_path, in_repo):
    path = tmp_path / "reacher.urdf.xacro"
    path.write_text(XACRO)
    robot = parse_robot(f"r={path}:tool0?reach:=0.45")
    assert (robot.urdf, robot.tip_link, robot.xacro_args) == (str(path), "tool0", "reach:=0.45")
    assert robot_env(robot)["PINNBOT_SIM_XACRO_ARGS"] == "reach:=0.45"
    assert arms.get(robot.arm).chain.joints[1].origin[2, 3] == pytest.approx(0.45)
    default = parse_robot(f"r={path}:tool0")
    assert default.xacro_args == "" and default.arm != robot.arm
    assert arms.get(default.arm).chain.joints[1].origin[2, 3] == pytest.approx(0.3)
    # Without a tip (the chain's single leaf), and the arguments still after the path.
    untipped = parse_robot(f"r={path}?reach:=0.45")
    assert untipped.tip_link == "tool0" and untipped.arm == robot.arm
    assert str(robot) == f"r={path}:tool0?reach:=0.45" and parse_robot(str(robot)) == robot


def test_the_launcher_exits_2_on_a_malformed_urdf_before_starting_anything(tmp_path):
    path = malformed(tmp_path)
    started = time.monotonic()
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "services.stack",
            "--robot",
            f"bad={path}",
            "--data-dir",
            str(tmp_path / "data"),
        ],
        cwd=ROOT,
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
    )
    took = time.monotonic() - started
    assert done.returncode == 2, done.stderr
    assert "joint 'elbow_joint'" in done.stderr and str(path) in done.stderr
    assert took < 10.0
    assert not (tmp_path / "data").exists()  # nothing was started
