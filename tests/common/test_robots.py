"""The fit check: a model fits its robot or the difference is named."""

import math
import re
import sys
from pathlib import Path

import pytest

from services.common.messages import Planar2RSpec, RobotDescription, UrdfSpec
from services.common.robots import fitting_spec, misfit
from services.kinematics import tool_camera

FULL = [[-math.pi, math.pi], [-math.pi, math.pi]]


def planar(lengths=(0.5, 0.4), limits=FULL, robot="arm0") -> RobotDescription:
    return RobotDescription(
        robot=robot,
        arm="planar2r",
        link_lengths=list(lengths),
        joint_names=["j1", "j2"],
        joint_limits=limits,
    )


def iiwa(limits=None) -> RobotDescription:
    chain = tool_camera.arm_chain("kuka_iiwa")
    limits = limits or [[lo, hi] for lo, hi in zip(chain.lower, chain.upper)]
    return RobotDescription(
        robot="arm2", arm="kuka_iiwa", joint_names=list(chain.joint_names), joint_limits=limits
    )


def test_the_same_planar_geometry_fits():
    assert misfit(Planar2RSpec(link_lengths=[0.5, 0.4]), planar()) is None
    assert misfit(Planar2RSpec(link_lengths=[0.5 + 5e-7, 0.4]), planar()) is None


def test_other_link_lengths_are_named():
    why = misfit(Planar2RSpec(link_lengths=[0.3, 0.2]), planar())
    assert (
        why is not None
        and why.startswith("link_lengths[0]")
        and "[0.3, 0.2]" in why
        and "[0.5, 0.4]" in why
    )
    why = misfit(Planar2RSpec(link_lengths=[0.5, 0.41]), planar())
    assert why is not None and why.startswith("link_lengths[1]")


def test_another_arm_kind_is_named():
    why = misfit(Planar2RSpec(), iiwa())
    assert why is not None and why.startswith("arm:") and "planar2r" in why and "kuka_iiwa" in why
    why = misfit(UrdfSpec(name="franka_panda"), iiwa())
    assert why is not None and "franka_panda" in why
    assert misfit(UrdfSpec(name="kuka_iiwa"), planar()).startswith("arm:")


def test_narrower_planar_limits_do_not_fit_a_full_circle_model_unless_it_records_them():
    narrow = [[-math.pi, math.pi], [-2.0, 2.0]]
    why = misfit(Planar2RSpec(), planar(limits=narrow))
    assert why is not None and why.startswith("joint_limits[1] (j2)") and "full circle" in why
    assert misfit(Planar2RSpec(), planar(limits=narrow), model_limits=narrow) is None


def test_spatial_fits_its_urdf_limits_only():
    assert misfit(UrdfSpec(name="kuka_iiwa"), iiwa()) is None
    chain = tool_camera.arm_chain("kuka_iiwa")
    limits = [[lo, hi] for lo, hi in zip(chain.lower, chain.upper)]
    limits[3] = [limits[3][0] / 2, limits[3][1]]
    why = misfit(UrdfSpec(name="kuka_iiwa"), iiwa(limits))
    assert why is not None and why.startswith("joint_limits[3]") and "URDF" in why


def test_fitting_spec_fits():
    for d in (planar(lengths=(0.3, 0.25)), iiwa()):
        assert misfit(fitting_spec(d), d) is None


def test_importable_without_torch():
    # The gateway imports this; the check must not drag torch in.
    import subprocess

    code = "import sys, services.common.robots; sys.exit('torch' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


# ---------------------------------------------------------------- a user's arm from its URDF

SIX_AXIS = Path(__file__).resolve().parents[1] / "data" / "arms" / "six_axis_arm.urdf"


@pytest.fixture(scope="module")
def urdf_robot() -> RobotDescription:
    """The description a sim_robot gives of the six-axis arm (built from its world)."""
    from services.sim_robot.config import SimRobotSettings
    from services.sim_robot.description import describe
    from services.sim_robot.spatial_world import SpatialArmWorld

    settings = SimRobotSettings(robot_id="ur", urdf=str(SIX_AXIS), tip_link="tool0", watchdog_s=0)
    with SpatialArmWorld(settings) as world:
        return describe(settings, world)


def test_a_urdf_spec_fits_the_robot_built_from_it(urdf_robot):
    assert (
        misfit(
            UrdfSpec(name=urdf_robot.arm, urdf=SIX_AXIS.read_text(), tip_link="tool0"), urdf_robot
        )
        is None
    )
    # Names are not compared: a label of the user's choosing fits too.
    assert (
        misfit(UrdfSpec(name="my arm", urdf=SIX_AXIS.read_text(), tip_link="tool0"), urdf_robot)
        is None
    )


def test_a_urdf_with_one_axis_changed_is_named_by_its_joint_and_axis(urdf_robot):
    text = SIX_AXIS.read_text()
    elbow = re.compile(r'(<joint name="elbow_joint".*?<axis xyz=")0 1 0(")', re.DOTALL)
    changed, count = elbow.subn(r"\g<1>1 0 0\g<2>", text)
    assert count == 1
    why = misfit(UrdfSpec(name="changed", urdf=changed, tip_link="tool0"), urdf_robot)
    assert why is not None and why.startswith("chain:")
    assert "joints[2] (elbow_joint)" in why and "axis" in why
    assert "[1, 0, 0] in the model" in why and "[0, 1, 0] on the robot" in why


def test_a_urdf_spec_with_another_tip_is_named(urdf_robot):
    why = misfit(UrdfSpec(name="ee", urdf=SIX_AXIS.read_text(), tip_link="ee_link"), urdf_robot)
    assert why is not None and why.startswith("chain:") and "tip_offset" in why


def test_fitting_spec_of_a_urdf_robot_carries_its_urdf_and_fits(urdf_robot):
    spec = fitting_spec(urdf_robot)
    assert isinstance(spec, UrdfSpec)
    assert (
        spec.urdf == SIX_AXIS.read_text()
        and spec.tip_link == "tool0"
        and spec.name == urdf_robot.arm
    )
    assert not spec.position_only  # six joints: the full pose
    assert misfit(spec, urdf_robot) is None
    # Through JSON, as pinn's fleet bootstrap receives it.
    assert (
        misfit(
            fitting_spec(RobotDescription.model_validate_json(urdf_robot.model_dump_json())),
            urdf_robot,
        )
        is None
    )


def test_a_planar_spec_against_a_urdf_robot_names_the_arm(urdf_robot):
    why = misfit(Planar2RSpec(), urdf_robot)
    assert (
        why is not None and why.startswith("arm:") and urdf_robot.arm in why and "planar2r" in why
    )
    why = misfit(
        UrdfSpec(name=urdf_robot.arm, urdf=SIX_AXIS.read_text(), tip_link="tool0"), planar()
    )
    assert why is not None and why.startswith("arm:")
