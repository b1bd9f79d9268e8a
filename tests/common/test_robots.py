"""The fit check: a model fits its robot or the difference is named."""

import math
import sys

from services.common.messages import Planar2RSpec, RobotDescription, UrdfSpec
from services.common.robots import fitting_spec, misfit
from services.kinematics import tool_camera

FULL = [[-math.pi, math.pi], [-math.pi, math.pi]]


def planar(lengths=(0.5, 0.4), limits=FULL, robot="arm0") -> RobotDescription:
    return RobotDescription(robot=robot, arm="planar2r", link_lengths=list(lengths), joint_names=["j1", "j2"], joint_limits=limits)


def iiwa(limits=None) -> RobotDescription:
    chain = tool_camera.arm_chain("kuka_iiwa")
    limits = limits or [[lo, hi] for lo, hi in zip(chain.lower, chain.upper)]
    return RobotDescription(robot="arm2", arm="kuka_iiwa", joint_names=list(chain.joint_names), joint_limits=limits)


def test_the_same_planar_geometry_fits():
    assert misfit(Planar2RSpec(link_lengths=[0.5, 0.4]), planar()) is None
    assert misfit(Planar2RSpec(link_lengths=[0.5 + 5e-7, 0.4]), planar()) is None


def test_other_link_lengths_are_named():
    why = misfit(Planar2RSpec(link_lengths=[0.3, 0.2]), planar())
    assert why is not None and why.startswith("link_lengths[0]") and "[0.3, 0.2]" in why and "[0.5, 0.4]" in why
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
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
