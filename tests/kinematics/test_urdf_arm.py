"""Users' URDFs and xacros as pinnbot arms: checked chains, passive joints, resources, records.

Real files in tmp_path and PyBullet's bundled ones; FK is compared with PyBullet in DIRECT mode."""

import copy
import json
import math
from pathlib import Path

import numpy as np
import pybullet
import pybullet_data
import pytest
from pybullet_utils.bullet_client import BulletClient

from services.kinematics.random_arm import random_chain_urdf
from services.kinematics.urdf import bundled_chain, bundled_urdf_path, load_chain
from services.kinematics.urdf_arm import (
    PassiveJoint,
    UrdfError,
    chain_misfit,
    chain_record,
    parse_urdf_arm,
)
from services.kinematics.urdf_files import (
    load_urdf_arm,
    parse_xacro_args,
    read_urdf_text,
    resolve_resource,
)

XARM6 = Path(pybullet_data.getDataPath()) / "xarm" / "xarm6_robot.urdf"


def _pybullet_tip_poses(
    urdf_path: Path, chain, qs: np.ndarray
) -> list[tuple[np.ndarray, np.ndarray]]:
    """PyBullet's pose of the chain's tip link frame at each configuration."""
    bc = BulletClient(connection_mode=pybullet.DIRECT)
    try:
        body = bc.loadURDF(str(urdf_path), useFixedBase=True)
        info = [bc.getJointInfo(body, j) for j in range(bc.getNumJoints(body))]
        joint_index = {i[1].decode(): i[0] for i in info}
        link_index = {i[12].decode(): i[0] for i in info}
        poses = []
        for q in qs:
            for name, value in zip(chain.joint_names, q):
                bc.resetJointState(body, joint_index[name], float(value))
            state = bc.getLinkState(body, link_index[chain.tip], computeForwardKinematics=True)
            rot = np.array(bc.getMatrixFromQuaternion(state[5])).reshape(3, 3)
            poses.append((np.array(state[4]), rot))
        return poses
    finally:
        bc.disconnect()


def _assert_fk_matches_pybullet(urdf_path: Path, chain, seed: int, count: int = 20) -> None:
    qs = np.random.default_rng(seed).uniform(chain.lower, chain.upper, (count, chain.dof))
    for q, (position, rotation) in zip(qs, _pybullet_tip_poses(urdf_path, chain, qs)):
        pose = chain.fk(q)
        # getLinkState's worldLinkFrame passes through single precision (see urdf.py): 1e-6.
        assert np.abs(pose[:3, 3] - position).max() < 1e-6
        assert np.abs(pose[:3, :3] - rotation).max() < 1e-6


# ---------------------------------------------------------------- PyBullet's arms


@pytest.mark.parametrize(
    ("name", "tip"),
    [("kuka_iiwa", None), ("kuka_iiwa", "lbr_iiwa_link_7"), ("franka_panda", "panda_hand")],
)
def test_bundled_arms_give_the_chain_of_urdf_py(name, tip):
    path = bundled_urdf_path(name)
    arm = load_urdf_arm(path, tip)
    reference = bundled_chain(name)
    assert chain_record(arm.chain) == chain_record(reference)
    assert chain_misfit(chain_record(arm.chain), chain_record(reference)) is None
    assert arm.base_dir == path.resolve().parent
    assert arm.chain.name == path.stem
    assert arm.urdf == path.read_text()
    assert arm.key == "urdf-" + arm.sha256[:12]


def test_panda_fingers_are_passive_and_the_mimic_kept():
    arm = load_urdf_arm(bundled_urdf_path("franka_panda"), "panda_hand")
    assert (arm.root, arm.tip, arm.chain.dof) == ("panda_link0", "panda_hand", 7)
    assert arm.passive == (
        PassiveJoint("panda_finger_joint1", "prismatic", 0.0, None),
        PassiveJoint("panda_finger_joint2", "prismatic", 0.0, ("panda_finger_joint1", 1.0, 0.0)),
    )


def test_panda_without_tip_is_refused_listing_its_leaves():
    with pytest.raises(UrdfError) as refused:
        load_urdf_arm(bundled_urdf_path("franka_panda"))
    for leaf in ("panda_leftfinger", "panda_rightfinger", "panda_grasptarget"):
        assert leaf in str(refused.value)
    assert "ROBOTS=" in str(refused.value)


def test_xarm6_has_six_joints_from_world_to_link6_and_matches_pybullet():
    # The file roots the arm at a "world" link by a fixed joint, and has <transmission>s whose
    # own <joint> elements must not be taken for joints of the tree.
    arm = load_urdf_arm(XARM6)
    assert (arm.root, arm.tip, arm.chain.dof) == ("world", "link6", 6)
    assert arm.chain.joint_names == [f"joint{i}" for i in range(1, 7)]
    assert arm.passive == ()
    _assert_fk_matches_pybullet(XARM6, arm.chain, seed=6)


# ---------------------------------------------------------------- a tree with a gripper

TREE = """<robot name="gripper_arm">
  <link name="base_link"/>
  {links}
  <link name="hand"/>
  <link name="finger_left"/>
  <link name="finger_right"/>
  {joints}
  <joint name="hand_joint" type="fixed">
    <parent link="link6"/><child link="hand"/><origin xyz="0 0 0.1" rpy="0 0 0.785"/>
  </joint>
  <joint name="finger_left_joint" type="prismatic">
    <parent link="hand"/><child link="finger_left"/><origin xyz="0 0.02 0.05"/>
    <axis xyz="0 1 0"/><limit lower="0.01" upper="0.04" velocity="0.2" effort="20"/>
  </joint>
  <joint name="finger_right_joint" type="prismatic">
    <parent link="hand"/><child link="finger_right"/><origin xyz="0 -0.02 0.05"/>
    <axis xyz="0 -1 0"/><limit lower="-0.04" upper="0.04" velocity="0.2" effort="20"/>
    <mimic joint="finger_left_joint" multiplier="1" offset="0.001"/>
  </joint>
</robot>
"""
AXES = ["0 0 1", "0 1 0", "0 1 0", "0 0 1", "0 1 0", "0 0 1"]


def _tree_urdf() -> str:
    links = "\n  ".join(f'<link name="link{i}"/>' for i in range(1, 7))
    joints = "\n  ".join(
        f'<joint name="j{i}" type="revolute">'
        f'<parent link="{"base_link" if i == 1 else f"link{i - 1}"}"/><child link="link{i}"/>'
        f'<origin xyz="0 0 0.2"/><axis xyz="{AXES[i - 1]}"/>'
        f'<limit lower="-2.5" upper="2.5" velocity="2" effort="50"/></joint>'
        for i in range(1, 7)
    )
    return TREE.format(links=links, joints=joints)


def test_tree_without_tip_is_refused_listing_the_fingers():
    with pytest.raises(UrdfError) as refused:
        parse_urdf_arm(_tree_urdf())
    assert "finger_left" in str(refused.value) and "finger_right" in str(refused.value)


def test_tree_with_tip_keeps_the_arm_and_holds_the_fingers():
    arm = parse_urdf_arm(_tree_urdf(), tip="hand")
    assert (arm.root, arm.tip, arm.chain.dof) == ("base_link", "hand", 6)
    assert arm.chain.joint_names == [f"j{i}" for i in range(1, 7)]
    assert arm.chain.name == "gripper_arm" and arm.base_dir is None
    assert np.allclose(arm.chain.tip_offset[:3, 3], [0, 0, 0.1])
    assert arm.passive == (
        PassiveJoint("finger_left_joint", "prismatic", 0.01, None),  # 0 clipped into [0.01, 0.04]
        PassiveJoint("finger_right_joint", "prismatic", 0.0, ("finger_left_joint", 1.0, 0.001)),
    )


def test_tree_to_a_finger_adds_its_joint_but_not_through_a_mimic():
    assert parse_urdf_arm(_tree_urdf(), tip="finger_left").chain.dof == 7
    with pytest.raises(UrdfError, match="finger_right_joint.*mimics"):
        parse_urdf_arm(_tree_urdf(), tip="finger_right")


# ---------------------------------------------------------------- generated arms


@pytest.mark.parametrize(("dof", "prismatic"), [(4, 0), (5, 0), (6, 0), (7, 0), (6, 1), (7, 2)])
def test_random_chain_parses_and_matches_pybullet(tmp_path, dof, prismatic):
    rng = np.random.default_rng(100 + dof + 10 * prismatic)
    text = random_chain_urdf(rng, dof, prismatic=prismatic)
    arm = parse_urdf_arm(text)
    chain = arm.chain
    assert (chain.dof, arm.root, arm.tip, arm.passive) == (dof, "base_link", "tool0", ())
    assert [j.kind for j in chain.joints].count("prismatic") == prismatic
    revolute = [j for j in chain.joints if j.kind == "revolute"]
    assert all(
        -math.pi < j.lower and j.upper < math.pi and j.upper - j.lower >= 2.0 for j in revolute
    )
    sliding = [j for j in chain.joints if j.kind == "prismatic"]
    assert all(j.lower == 0.0 and 0.0 < j.upper <= 0.3 for j in sliding)
    assert all(math.isfinite(j.velocity) and math.isfinite(j.effort) for j in chain.joints)
    gaps = [np.linalg.norm(j.origin[:3, 3]) for j in chain.joints]
    assert all(0.05 <= g <= 0.35 for g in gaps)
    assert np.allclose(chain.joints[0].origin[:2, 3], 0.0)  # the first joint on the base's z
    path = tmp_path / "random.urdf"
    path.write_text(text)
    _assert_fk_matches_pybullet(path, chain, seed=dof, count=10)


def test_random_chain_is_deterministic_and_every_link_has_a_body():
    a = random_chain_urdf(np.random.default_rng(7), 6, prismatic=1)
    assert a == random_chain_urdf(np.random.default_rng(7), 6, prismatic=1)
    assert a != random_chain_urdf(np.random.default_rng(8), 6, prismatic=1)
    import xml.etree.ElementTree as ET

    links = ET.fromstring(a).findall("link")
    assert [link.get("name") for link in links] == [
        "base_link",
        *[f"link_{i}" for i in range(1, 7)],
        "tool0",
    ]
    for link in links:
        assert float(link.find("inertial/mass").get("value")) > 0
        assert link.find("inertial/inertia") is not None
        for part in ("visual", "collision"):
            assert (
                link.find(f"{part}/geometry/cylinder") is not None
                or link.find(f"{part}/geometry/box") is not None
            )
    with pytest.raises(ValueError):
        random_chain_urdf(np.random.default_rng(0), 3, prismatic=4)


# ---------------------------------------------------------------- xacro

SEGMENT = """  <xacro:macro name="segment" params="n parent z">
    <link name="link${n}"/>
    <joint name="joint${n}" type="revolute">
      <parent link="${parent}"/>
      <child link="link${n}"/>
      <origin xyz="0 0 ${z}" rpy="0 0 0"/>
      <axis xyz="0 1 0"/>
      <limit lower="-1.5" upper="1.5" velocity="1" effort="10"/>
    </joint>
  </xacro:macro>
"""
XACRO = (
    """<?xml version="1.0"?>
<robot name="two_link" xmlns:xacro="http://www.ros.org/wiki/xacro">
  <xacro:arg name="l1" default="0.3"/>
"""
    + SEGMENT
    + """  <link name="base"/>
  <xacro:segment n="1" parent="base" z="0.1"/>
  <xacro:segment n="2" parent="link1" z="$(arg l1)"/>
</robot>
"""
)


def test_xacro_macro_and_arg(tmp_path):
    path = tmp_path / "two_link.urdf.xacro"
    path.write_text(XACRO)
    default = load_urdf_arm(path)
    longer = load_urdf_arm(path, xacro_args=parse_xacro_args("l1:=0.5"))
    assert default.chain.name == "two_link" and default.chain.dof == 2 and default.tip == "link2"
    assert default.chain.joints[1].origin[2, 3] == pytest.approx(0.3)
    assert longer.chain.joints[1].origin[2, 3] == pytest.approx(0.5)
    assert default.sha256 != longer.sha256
    assert "xacro:" not in default.urdf and default.urdf == read_urdf_text(path)
    # xacro keeps args in module state: a later call without args is back to the default.
    assert load_urdf_arm(path).sha256 == default.sha256


def test_xacro_saved_as_urdf_is_still_processed(tmp_path):
    path = tmp_path / "two_link.urdf"
    path.write_text(XACRO)
    assert load_urdf_arm(path, xacro_args={"l1": "0.25"}).chain.joints[1].origin[
        2, 3
    ] == pytest.approx(0.25)


def test_xacro_failure_and_missing_file_are_urdf_errors(tmp_path):
    broken = tmp_path / "broken.xacro"
    broken.write_text(XACRO.replace('z="0.1"', 'z="${no_such_property}"'))
    with pytest.raises(UrdfError, match="no_such_property"):
        read_urdf_text(broken)
    missing = tmp_path / "nowhere.urdf"
    with pytest.raises(UrdfError, match="nowhere.urdf"):
        load_urdf_arm(missing)


SEGMENT_MACRO = (
    '<?xml version="1.0"?>\n<robot xmlns:xacro="http://www.ros.org/wiki/xacro">\n'
    + SEGMENT
    + "</robot>\n"
)


def test_a_xacro_finds_its_description_package_through_the_package_path(tmp_path, monkeypatch):
    """A vendor's xacro includes its macros with `$(find its_description)`: found in
    PINNBOT_URDF_PACKAGE_PATH (a workspace's src/ folder here) with no ROS installed; a package
    that is nowhere is a UrdfError naming it and the variable."""
    package = tmp_path / "ws" / "src" / "my_arm_description"
    (package / "urdf").mkdir(parents=True)
    (package / "package.xml").write_text("<package><name>my_arm_description</name></package>")
    (package / "urdf" / "segment.xacro").write_text(SEGMENT_MACRO)
    top = tmp_path / "cell.urdf.xacro"
    top.write_text(
        """<?xml version="1.0"?>
<robot name="cell" xmlns:xacro="http://www.ros.org/wiki/xacro">
  <xacro:include filename="$(find my_arm_description)/urdf/segment.xacro"/>
  <link name="base"/>
  <xacro:segment n="1" parent="base" z="0.1"/>
  <xacro:segment n="2" parent="link1" z="0.3"/>
</robot>
"""
    )
    monkeypatch.delenv("ROS_PACKAGE_PATH", raising=False)
    monkeypatch.delenv("PINNBOT_URDF_PACKAGE_PATH", raising=False)
    with pytest.raises(
        UrdfError, match=r"\$\(find my_arm_description\).*PINNBOT_URDF_PACKAGE_PATH"
    ):
        read_urdf_text(top)
    monkeypatch.setenv("PINNBOT_URDF_PACKAGE_PATH", f"/nowhere:{tmp_path / 'ws'}")
    arm = load_urdf_arm(top)
    assert arm.chain.dof == 2 and arm.tip == "link2"
    assert arm.chain.joints[1].origin[2, 3] == pytest.approx(0.3)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("a:=1 b:=two", {"a": "1", "b": "two"}),
        ("a=1,b=two", {"a": "1", "b": "two"}),
        (" a:=1 ,  b=x/y.z ", {"a": "1", "b": "x/y.z"}),
        ("", {}),
    ],
)
def test_parse_xacro_args(text, expected):
    assert parse_xacro_args(text) == expected


@pytest.mark.parametrize("text", ["novalue", "a:=1 =2", ":=3"])
def test_parse_xacro_args_refuses_a_malformed_item(text):
    with pytest.raises(UrdfError):
        parse_xacro_args(text)


# ---------------------------------------------------------------- resources


def _touch(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("solid mesh\n")
    return path


@pytest.fixture
def no_package_path(monkeypatch):
    monkeypatch.delenv("PINNBOT_URDF_PACKAGE_PATH", raising=False)
    monkeypatch.delenv("ROS_PACKAGE_PATH", raising=False)
    return monkeypatch


def test_package_url_against_pinnbot_package_path(tmp_path, no_package_path):
    mesh = _touch(tmp_path / "pkgs" / "my_robot" / "meshes" / "base.stl")
    no_package_path.setenv(
        "PINNBOT_URDF_PACKAGE_PATH", f"::{tmp_path / 'empty'}::{tmp_path / 'pkgs'}"
    )
    assert resolve_resource("package://my_robot/meshes/base.stl", None) == mesh
    assert resolve_resource("package://my_robot/meshes/none.stl", None) is None
    assert resolve_resource("package://other/meshes/base.stl", None) is None


def test_package_url_against_ros_package_path_naming_the_package_itself(tmp_path, no_package_path):
    mesh = _touch(tmp_path / "ros" / "arm_description" / "meshes" / "link1.dae")
    no_package_path.setenv("ROS_PACKAGE_PATH", str(tmp_path / "ros" / "arm_description"))
    assert resolve_resource("package://arm_description/meshes/link1.dae", None) == mesh


def test_pinnbot_package_path_comes_before_ros_package_path(tmp_path, no_package_path):
    ours = _touch(tmp_path / "a" / "arm" / "m.stl")
    _touch(tmp_path / "b" / "arm" / "m.stl")
    no_package_path.setenv("PINNBOT_URDF_PACKAGE_PATH", str(tmp_path / "a"))
    no_package_path.setenv("ROS_PACKAGE_PATH", str(tmp_path / "b"))
    assert resolve_resource("package://arm/m.stl", None) == ours
    # An explicit path list replaces the environment.
    assert (
        resolve_resource("package://arm/m.stl", None, [str(tmp_path / "b")])
        == tmp_path / "b" / "arm" / "m.stl"
    )


def test_package_url_inside_a_workspace_needs_package_xml(tmp_path, no_package_path):
    mesh = _touch(tmp_path / "ws" / "src" / "repo" / "ws_arm" / "meshes" / "l.stl")
    no_package_path.setenv("PINNBOT_URDF_PACKAGE_PATH", str(tmp_path / "ws"))
    assert resolve_resource("package://ws_arm/meshes/l.stl", None) is None  # no package.xml yet
    (tmp_path / "ws" / "src" / "repo" / "ws_arm" / "package.xml").write_text("<package/>")
    assert resolve_resource("package://ws_arm/meshes/l.stl", None) == mesh


def test_relative_absolute_and_file_urls(tmp_path, no_package_path):
    mesh = _touch(tmp_path / "robot" / "meshes" / "l.stl")
    base = tmp_path / "robot"
    assert resolve_resource("meshes/l.stl", base) == mesh
    assert resolve_resource("meshes/l.stl", None) is None
    assert resolve_resource(str(mesh), None) == mesh
    assert resolve_resource(f"file://{mesh}", None) == mesh
    assert resolve_resource("meshes/missing.stl", base) is None
    assert resolve_resource(f"file://{tmp_path}/missing.stl", base) is None


def test_xarm_meshes_resolve_from_its_folder(no_package_path):
    no_package_path.setenv("ROS_PACKAGE_PATH", str(XARM6.parent))
    mesh = resolve_resource("package://xarm_description/meshes/xarm6/visual/base.stl", None)
    assert mesh is not None and mesh.is_file()


# ---------------------------------------------------------------- malformed URDFs


def _arm(*joints: str, links=("base", "l1", "l2")) -> str:
    return (
        "<robot name='r'>"
        + "".join(f"<link name='{n}'/>" for n in links)
        + "".join(joints)
        + "</robot>"
    )


def _joint(name, kind="revolute", parent="base", child="l1", inner=None) -> str:
    if inner is None:
        inner = "<axis xyz='0 0 1'/><limit lower='-1' upper='1' velocity='1' effort='1'/>"
    ends = f"<parent link='{parent}'/><child link='{child}'/>"
    return f"<joint name='{name}' type='{kind}'>{ends}{inner}</joint>"


J2 = _joint("j2", parent="l1", child="l2")
LIMIT = "<limit lower='-1' upper='1' velocity='1' effort='1'/>"

MALFORMED = {
    "not xml": ("<robot name='r'><link name='a'>", None, ["not XML"]),
    "root not robot": ("<model name='m'/>", None, ["<model>"]),
    "no parent": (
        _arm("<joint name='jp' type='fixed'><child link='l1'/></joint>", J2),
        None,
        ["jp", "parent"],
    ),
    "no child": (
        _arm("<joint name='jc' type='fixed'><parent link='base'/></joint>", J2),
        None,
        ["jc", "child"],
    ),
    "unknown link": (_arm(_joint("j1", child="ghost"), J2), None, ["j1", "ghost"]),
    "child of two joints": (
        _arm(_joint("j1"), J2, _joint("j3", parent="base", child="l2")),
        None,
        ["l2", "j2", "j3"],
    ),
    "cycle": (
        _arm(_joint("j1", parent="l2", child="l1"), _joint("j2", parent="l1", child="l2")),
        None,
        ["l1", "l2", "cycle"],
    ),
    "two roots": (_arm(_joint("j1")), None, ["base", "l2", "root"]),
    "floating": (
        _arm(_joint("j1", kind="floating", inner=""), J2),
        None,
        ["j1", "floating", "fixed base"],
    ),
    "planar": (
        _arm(_joint("j1", kind="planar", inner="<axis xyz='0 0 1'/>"), J2),
        None,
        ["j1", "planar"],
    ),
    "nan xyz": (
        _arm(_joint("j1", inner="<origin xyz='0 nan 0'/><axis xyz='0 0 1'/>" + LIMIT), J2),
        None,
        ["j1", "xyz"],
    ),
    "inf rpy": (
        _arm(_joint("j1", inner="<origin rpy='0 0 inf'/><axis xyz='0 0 1'/>" + LIMIT), J2),
        None,
        ["j1", "rpy"],
    ),
    "word in axis": (
        _arm(_joint("j1", inner="<axis xyz='0 zero 1'/>" + LIMIT), J2),
        None,
        ["j1", "axis"],
    ),
    "two numbers in origin": (
        _arm(_joint("j1", inner="<origin xyz='0 1'/><axis xyz='0 0 1'/>" + LIMIT), J2),
        None,
        ["j1", "xyz"],
    ),
    "nan limit": (
        _arm(_joint("j1", inner="<axis xyz='0 0 1'/><limit lower='nan' upper='1'/>"), J2),
        None,
        ["j1", "lower"],
    ),
    "word velocity": (
        _arm(
            _joint("j1", inner="<axis xyz='0 0 1'/><limit lower='0' upper='1' velocity='fast'/>"),
            J2,
        ),
        None,
        ["j1", "velocity"],
    ),
    "zero axis": (
        _arm(_joint("j1", inner="<axis xyz='0 0 0'/>" + LIMIT), J2),
        None,
        ["j1", "zero"],
    ),
    "lower above upper": (
        _arm(_joint("j1", inner="<axis xyz='0 0 1'/><limit lower='1' upper='-1'/>"), J2),
        None,
        ["j1", "lower"],
    ),
    "revolute without limit": (
        _arm(_joint("j1", inner="<axis xyz='0 0 1'/>"), J2),
        None,
        ["j1", "<limit>"],
    ),
    "prismatic without limit": (
        _arm(_joint("j1"), _joint("j2", "prismatic", "l1", "l2", "<axis xyz='1 0 0'/>")),
        None,
        ["j2", "<limit>"],
    ),
    "tip not a link": (_arm(_joint("j1"), J2), "nope", ["tip", "nope", "base, l1, l2"]),
    "no movable joint": (
        _arm(_joint("j1", kind="fixed", inner=""), J2),
        "l1",
        ["base", "l1", "no movable"],
    ),
    "mimic on chain": (
        _arm(
            _joint("j1"),
            _joint(
                "j2",
                parent="l1",
                child="l2",
                inner="<axis xyz='0 0 1'/>" + LIMIT + "<mimic joint='j1'/>",
            ),
        ),
        None,
        ["j2", "mimic"],
    ),
    "unknown type": (_arm(_joint("j1", kind="hinge"), J2), None, ["j1", "hinge"]),
    "mimic of nothing": (
        _arm(
            _joint("j1"),
            J2,
            _joint(
                "jf",
                "prismatic",
                "l1",
                "f",
                "<axis xyz='1 0 0'/>" + LIMIT + "<mimic joint='ghost_joint'/>",
            ),
            links=("base", "l1", "l2", "f"),
        ),
        "l2",
        ["jf", "ghost_joint"],
    ),
    "nan mimic": (
        _arm(
            _joint("j1"),
            J2,
            _joint(
                "jf",
                "prismatic",
                "l1",
                "f",
                "<axis xyz='1 0 0'/>" + LIMIT + "<mimic joint='j1' multiplier='nan'/>",
            ),
            links=("base", "l1", "l2", "f"),
        ),
        "l2",
        ["jf", "multiplier"],
    ),
    "duplicate joint": (
        _arm(_joint("j1"), _joint("j1", parent="l1", child="l2")),
        None,
        ["j1", "twice"],
    ),
}


@pytest.mark.parametrize("case", list(MALFORMED), ids=list(MALFORMED))
def test_malformed_urdf_is_refused_naming_the_element(case):
    text, tip, words = MALFORMED[case]
    with pytest.raises(UrdfError) as refused:
        parse_urdf_arm(text, tip=tip)
    for word in words:
        assert word in str(refused.value), str(refused.value)


def test_the_well_formed_variants_of_the_malformed_cases_parse():
    assert parse_urdf_arm(_arm(_joint("j1"), J2)).chain.dof == 2
    # A fixed joint from "world", and fixed joints with zero axes (exporters write them): fine.
    world = _arm(
        _joint("w", kind="fixed", parent="world", child="base", inner="<axis xyz='0 0 0'/>"),
        _joint("j1"),
        J2,
        links=("world", "base", "l1", "l2"),
    )
    arm = parse_urdf_arm(world)
    assert (arm.root, arm.tip, arm.chain.dof) == ("world", "l2", 2)


def test_a_long_link_list_is_cut():
    names = [f"link_{i:02d}" for i in range(30)]
    joints = [_joint(f"j{i}", parent=names[i - 1], child=names[i]) for i in range(1, 30)]
    with pytest.raises(UrdfError) as refused:
        parse_urdf_arm(_arm(*joints, links=names), tip="nope")
    assert (
        "link_19" in str(refused.value)
        and "link_20" not in str(refused.value)
        and "…" in str(refused.value)
    )


def test_load_chain_still_refuses_as_before(tmp_path):
    path = tmp_path / "a.urdf"
    path.write_text(_arm(_joint("j1"), J2))
    assert load_chain(path, "l2").name == "a"
    with pytest.raises(ValueError, match=f"'nope' is not in {path}"):
        load_chain(path, "nope")


# ---------------------------------------------------------------- records and misfits


@pytest.fixture(scope="module")
def kuka_record():
    return chain_record(bundled_chain("kuka_iiwa"))


def test_chain_record_is_json_and_round_trips(kuka_record):
    chain = bundled_chain("kuka_iiwa")
    back = json.loads(json.dumps(kuka_record))
    assert back == kuka_record
    assert (back["root"], back["tip"]) == (chain.root, chain.tip)
    for joint, record in zip(chain.joints, back["joints"]):
        assert record["name"] == joint.name and record["type"] == joint.kind
        assert np.array_equal(record["axis"], joint.axis) and np.array_equal(
            record["origin"], joint.origin
        )
        assert (record["lower"], record["upper"], record["velocity"], record["effort"]) == (
            joint.lower,
            joint.upper,
            joint.velocity,
            joint.effort,
        )
    assert np.array_equal(back["tip_offset"], chain.tip_offset)


def test_chain_record_writes_no_infinity():
    text = _arm(_joint("j1", kind="continuous", inner="<axis xyz='0 0 1'/>"), J2)
    record = chain_record(parse_urdf_arm(text).chain)
    assert record["joints"][0]["velocity"] is None and record["joints"][0]["effort"] is None
    assert record["joints"][0]["lower"] == -math.pi
    assert "Infinity" not in json.dumps(record)


def test_misfit_none_for_the_same_chain_whatever_its_names(kuka_record):
    renamed = copy.deepcopy(kuka_record)
    renamed["root"], renamed["tip"] = "a", "b"
    for i, joint in enumerate(renamed["joints"]):
        joint["name"] = f"other_{i}"
    assert chain_misfit(kuka_record, renamed) is None
    nudged = copy.deepcopy(kuka_record)
    nudged["joints"][1]["lower"] += 1e-9
    assert chain_misfit(kuka_record, nudged) is None


def test_misfit_names_the_joint_and_what_differs(kuka_record):
    robot = copy.deepcopy(kuka_record)
    robot["joints"][2]["axis"] = [0.0, 1.0, 0.0]
    message = chain_misfit(kuka_record, robot)
    assert "joints[2]" in message and "lbr_iiwa_joint_3" in message and "axis" in message
    assert "[0, 0, 1] in the model, [0, 1, 0] on the robot" in message

    robot = copy.deepcopy(kuka_record)
    robot["joints"][3]["upper"] = 1.0
    message = chain_misfit(kuka_record, robot)
    assert "joints[3]" in message and "lbr_iiwa_joint_4" in message and "upper" in message

    robot = copy.deepcopy(kuka_record)
    robot["joints"][0]["origin"][2][3] += 0.01
    assert "origin xyz" in chain_misfit(kuka_record, robot)

    robot = copy.deepcopy(kuka_record)
    robot["joints"][4]["type"] = "continuous"
    assert "type" in chain_misfit(kuka_record, robot)

    robot = copy.deepcopy(kuka_record)
    robot["tip_offset"][0][3] = 0.05
    assert "tip_offset" in chain_misfit(kuka_record, robot)

    robot = copy.deepcopy(kuka_record)
    robot["joints"].pop()
    assert chain_misfit(kuka_record, robot) == "joint count: 7 in the model, 6 on the robot"
