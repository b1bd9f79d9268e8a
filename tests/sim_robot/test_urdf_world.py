"""Pure tier: a user's arm from its URDF in PyBullet (DIRECT), without Zenoh: loaded whatever its
meshes, described with its URDF, moved by the derived PID, its scene bounded by its planned reach.

The arms: tests/data/arms (a six-axis arm whose meshes are absent, a five-axis arm with a mimic
gripper), PyBullet's own xArm6, and variants of them written to tmp_path."""

import hashlib
import logging
import math
import re
from pathlib import Path

import numpy as np
import pybullet_data
import pytest

from services.kinematics import arms, tool_camera
from services.kinematics.tool_extent import camera_offset
from services.sim_robot import spatial_world, urdf_meshes
from services.sim_robot.config import SimRobotSettings
from services.sim_robot.description import describe
from services.sim_robot.spatial_world import SpatialArmWorld, world_for
from services.sim_robot.world import SceneError

ARMS_DIR = Path(__file__).resolve().parents[1] / "data" / "arms"
SIX_AXIS = ARMS_DIR / "six_axis_arm.urdf"
FIVE_AXIS = ARMS_DIR / "five_axis_gripper_arm.urdf"
DESK_ARM = ARMS_DIR / "desk_arm_5dof.urdf"
XARM6 = Path(pybullet_data.getDataPath()) / "xarm" / "xarm6_robot.urdf"
LOGGER = "services.sim_robot"
TINY_OBJ = "v 0 0 0\nv 0.02 0 0\nv 0 0.02 0\nv 0 0 0.02\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"
"""A tetrahedron, 2 cm: a mesh PyBullet reads."""


def settings(urdf: Path | str, tip: str = "tool0", **kw) -> SimRobotSettings:
    return SimRobotSettings(urdf=str(urdf), tip_link=tip, watchdog_s=0, **kw)


@pytest.fixture(autouse=True)
def no_package_path(monkeypatch):
    monkeypatch.delenv("PINNBOT_URDF_PACKAGE_PATH", raising=False)
    monkeypatch.delenv("ROS_PACKAGE_PATH", raising=False)
    return monkeypatch


def warnings_of(caplog) -> list[str]:
    return [
        r.getMessage() for r in caplog.records if r.name == LOGGER and r.levelno == logging.WARNING
    ]


@pytest.fixture(scope="module")
def six_axis():
    with SpatialArmWorld(settings(SIX_AXIS)) as world:
        yield world


@pytest.fixture(scope="module")
def five_axis():
    with SpatialArmWorld(settings(FIVE_AXIS)) as world:
        yield world


# ---------------------------------------------------------------- loading


def test_missing_meshes_load_as_primitives_with_one_warning_naming_them(caplog):
    caplog.set_level(logging.WARNING, logger=LOGGER)
    with world_for(settings(SIX_AXIS)) as world:
        assert isinstance(world, SpatialArmWorld)
        assert world.dof == 6
    warned = warnings_of(caplog)
    assert len(warned) == 1, warned
    mentioned = set(re.findall(r"package://\S+?\.(?:dae|stl)", warned[0]))
    referenced = set(re.findall(r'filename="([^"]+)"', SIX_AXIS.read_text()))
    assert len(referenced) == 14 and mentioned == referenced
    assert "drawn as primitives" in warned[0] and str(SIX_AXIS.name) in warned[0]


def test_a_urdf_with_every_mesh_a_primitive_logs_nothing(caplog):
    caplog.set_level(logging.WARNING, logger=LOGGER)
    with world_for(settings(FIVE_AXIS)) as world:
        assert world.dof == 5
    assert warnings_of(caplog) == []


def test_the_description_carries_the_urdf_and_its_plan(six_axis):
    s = six_axis.settings
    d = describe(s, six_axis)
    text = SIX_AXIS.read_text()
    assert d.arm == six_axis.arm_name and re.fullmatch(r"urdf-[0-9a-f]{12}", d.arm)
    assert d.urdf == text and d.urdf_sha256 == hashlib.sha256(text.encode()).hexdigest()
    assert d.tip_link == "tool0"
    mount = np.array(d.camera_in_tip)
    assert mount.shape == (4, 4) and np.array_equal(mount, six_axis.model.camera_in_tip)
    assert d.chain is not None and len(d.chain["joints"]) == 6 and d.chain["tip"] == "tool0"
    assert [j["name"] for j in d.chain["joints"]] == d.joint_names == list(six_axis.joint_names)
    assert d.view_height_m > 0 and d.view_height_m == six_axis.plan.view_height_m
    assert d.view_tilt_rad == 0.0  # it looks straight down
    near, far = d.object_reach_m
    assert 0 <= near < far
    assert d.link_lengths == [] and len(d.joint_limits) == 6


def test_the_world_starts_at_the_planned_ready_pose_looking_down(six_axis):
    six_axis.reset_joints(six_axis.tuning.ready_pose)
    eye, rotation = six_axis.camera_pose()  # from the simulated links
    assert eye[2] == pytest.approx(six_axis.plan.view_height_m, abs=1e-3)
    assert rotation[:, 2] @ [0, 0, 1] > math.cos(math.radians(1.0))
    assert eye == pytest.approx(six_axis.kinematic_eye(six_axis.joint_positions()), abs=1e-6)


def test_an_arm_that_views_obliquely_starts_so_and_says_so_in_its_description():
    """The desk arm sees the table from a useful height only obliquely (`workspace.TILTS_RAD`):
    it starts with its camera tilted as planned, and its description carries the tilt the loop
    then holds."""
    with SpatialArmWorld(settings(DESK_ARM, tip="")) as world:
        d = describe(world.settings, world)
        assert d.view_tilt_rad == world.plan.view_tilt_rad > 0
        # Its pan turns ±1.9 rad: a placement behind it is refused, naming the headings.
        assert tuple(d.object_headings_rad) == world.plan.object_headings_rad
        middle = sum(d.object_reach_m) / 2
        with pytest.raises(SceneError) as refused:
            world.place_object([-middle, 0.0])
        assert refused.value.field == "position" and "outside the headings" in str(refused.value)
        placed = world.place_object([middle, 0.0])
        world.remove_object(placed.object_id)
        world.reset_joints(world.tuning.ready_pose)
        eye, rotation = world.camera_pose()  # from the simulated links
        assert eye[2] == pytest.approx(d.view_height_m, abs=1e-3)
        assert rotation[2, 2] == pytest.approx(math.cos(d.view_tilt_rad), abs=1e-3)
        _, header = world.render()
        assert header.intrinsics.depth == pytest.approx(world.plan.view_depth_m, abs=2e-3)


# ---------------------------------------------------------------- moving


def test_the_arm_moves_to_a_target_and_settles_within_1mm(six_axis):
    ready = np.array(six_axis.tuning.ready_pose)
    six_axis.reset_joints(ready)
    target = ready + np.array([0.4, -0.3, 0.3, 0.3, -0.4, 0.5])
    assert six_axis.chain.within_limits(target)
    six_axis.set_target(target)
    took = six_axis.step_until_settled(tolerance_m=1e-3, timeout_s=3.0)
    assert took is not None and took > 0
    assert np.linalg.norm(six_axis.measured_eye() - six_axis.kinematic_eye(target)) <= 1e-3
    assert np.abs(six_axis.joint_positions() - target).max() < 5e-3
    gains = six_axis.pid.gains
    assert all(v <= j.velocity for v, j in zip(gains.max_velocity, six_axis.chain.joints))
    assert all(e <= j.effort for e, j in zip(gains.max_effort, six_axis.chain.joints))


def test_objects_are_placed_within_the_planned_reach_only(six_axis):
    near, far = six_axis.near_reach, six_axis.far_reach
    assert (near, far) == six_axis.plan.object_reach_m
    for r in (near / 2, far + 0.05):
        with pytest.raises(SceneError) as refused:
            six_axis.place_object([r, 0.0])
        assert refused.value.field == "position"
        assert "outside its reach" in str(refused.value) and f"[{near:.3g}, {far:.3g}] m" in str(
            refused.value
        )
    middle = (near + far) / 2
    placed = six_axis.place_object([middle * math.cos(1.0), middle * math.sin(1.0)])
    assert [o.object_id for o in six_axis.objects()] == [placed.object_id]
    six_axis.remove_object(placed.object_id)


def test_the_camera_renders_with_the_arm_key_in_the_header(six_axis):
    six_axis.reset_joints(six_axis.tuning.ready_pose)
    rgb, header = six_axis.render()
    s = six_axis.settings
    assert rgb.shape == (s.image_height, s.image_width, 3) and rgb.dtype == np.uint8
    assert header.arm == six_axis.arm_name and header.robot == s.robot_id
    assert header.joint_position == pytest.approx(list(six_axis.tuning.ready_pose), abs=1e-9)
    assert header.intrinsics.depth == pytest.approx(six_axis.plan.view_height_m, abs=1e-3)
    assert len(np.unique(rgb.reshape(-1, 3), axis=0)) == 1  # a blank table, none of the arm in view
    # The header's arm turns the image into the world in any process that knows the arm.
    eye, _ = tool_camera.camera_pose(header.arm, header.joint_position)
    assert eye == pytest.approx(six_axis.camera_pose()[0], abs=1e-6)


# ---------------------------------------------------------------- the gripper arm


def test_the_fingers_are_held_and_the_mimic_finger_as_it_mimics(five_axis):
    c, body = five_axis.client, five_axis.body
    index = {c.getJointInfo(body, j)[1].decode(): j for j in range(c.getNumJoints(body))}
    left, right = index["finger_left_joint"], index["finger_right_joint"]
    assert set(five_axis.passive) == {left, right}
    assert not {left, right} & set(five_axis.joint_indices)
    # The left finger's own hold is its lower limit (0 clipped into [0.005, 0.035]); the right
    # one's limits would hold it at 0, but it mimics the left (multiplier 1, offset 0).
    assert five_axis.passive[left][0] == pytest.approx(0.005)
    assert five_axis.passive[right][0] == pytest.approx(0.005)
    ready = np.array(five_axis.tuning.ready_pose)
    five_axis.reset_joints(ready)
    five_axis.set_target(ready + np.array([0.5, 0.3, -0.3, 0.2, 0.6]))
    assert five_axis.step_until_settled(tolerance_m=1e-3, timeout_s=3.0) is not None
    for finger in (left, right):
        assert c.getJointState(body, finger)[0] == pytest.approx(0.005, abs=2e-4)


def test_xarm6_loads_with_its_single_leaf_as_tip_and_settles(no_package_path):
    no_package_path.setenv(
        "ROS_PACKAGE_PATH", str(XARM6.parent)
    )  # its meshes: package://xarm_description
    with world_for(settings(XARM6, tip="")) as world:
        assert world.chain.tip == "link6" and world.dof == 6
        assert world.joint_names == tuple(f"joint{i}" for i in range(1, 7))
        ready = np.array(world.tuning.ready_pose)
        assert world.chain.within_limits(ready)
        target = np.clip(
            ready + np.array([0.3, 0.2, -0.2, 0.3, -0.3, 0.4]), world.chain.lower, world.chain.upper
        )
        world.set_target(target)
        assert world.step_until_settled(tolerance_m=1e-3, timeout_s=3.0) is not None
        assert np.linalg.norm(world.measured_eye() - world.kinematic_eye(target)) <= 1e-3


def test_the_xarm6s_red_link_in_view_is_not_taken_for_the_object(no_package_path):
    # Looking down at an object 0.10 m from its base, the xArm6 has a red link of its own in
    # view (its file's "Red" material, in the locator's hue range); a detection that counted it
    # gave the loop a next goal once the object was reached, and the camera chased the arm.
    from services.perception.locator import Locator, detect

    with world_for(settings(XARM6, tip="")) as world:
        placed = world.place_object([0.0675, 0.0786])
        world.reset_joints(np.array([0.86, -1.61, -0.21, 0.0, 1.81, 0.86]))  # the camera over it
        rgb, header = world.render()
        sized = detect(rgb, header, Locator(object_radius_m=world.settings.object_radius_m), 0.0)
        unsized = detect(rgb, header, Locator(), 0.0)
        eye, rotation = world.camera_pose()
    assert len(unsized.objects) >= 2  # the link is in view, in the object's colour
    assert len(sized.objects) == 1
    seen = tool_camera.table_point(
        eye, rotation, sized.objects[0].position, header.intrinsics.depth
    )
    assert np.hypot(*(seen[:2] - np.asarray(placed.position[:2]))) < 0.005


def test_a_moving_link_without_inertial_loads_and_is_named(tmp_path, caplog):
    text = FIVE_AXIS.read_text()
    inertial = re.compile(r'(<link name="forearm">\s*)<inertial>.*?</inertial>', re.DOTALL)
    assert len(inertial.findall(text)) == 1
    path = tmp_path / "no_inertial.urdf"
    path.write_text(inertial.sub(r"\1", text))
    caplog.set_level(logging.WARNING, logger=LOGGER)
    with SpatialArmWorld(settings(path)) as world:
        c = world.client
        forearm = next(
            j
            for j in range(c.getNumJoints(world.body))
            if c.getJointInfo(world.body, j)[12] == b"forearm"
        )
        assert c.getDynamicsInfo(world.body, forearm)[0] == pytest.approx(
            urdf_meshes.DEFAULT_MASS_KG
        )
    warned = [m for m in warnings_of(caplog) if "no mass and inertia" in m]
    assert len(warned) == 1 and "forearm" in warned[0]
    for other in ("upper_arm", "wrist", "hand", "turret"):
        assert not re.search(rf"\b{other}\b", warned[0].split(": ", 1)[1])


def test_joints_whose_urdf_limits_are_zero_get_the_default_caps(tmp_path):
    """velocity="0" effort="0" (a URDF that gives no limits) is read as no limit, not as a joint
    that may not move."""
    text = FIVE_AXIS.read_text()
    assert text.count('effort="40" velocity="2.5"') == 1
    path = tmp_path / "zero_limits.urdf"
    path.write_text(text.replace('effort="40" velocity="2.5"', 'effort="0" velocity="0"'))
    with SpatialArmWorld(settings(path)) as world:
        elbow = world.joint_names.index("elbow_pitch")
        gains = world.pid.gains
        assert gains.max_velocity[elbow] == spatial_world.DEFAULT_VELOCITY
        assert gains.max_effort[elbow] == spatial_world.DEFAULT_EFFORT
        assert gains.max_velocity[0] == 2.0 and gains.max_effort[0] == 80.0  # the others' own
        ready = np.array(world.tuning.ready_pose)
        world.set_target(ready + np.array([0.2, 0.2, -0.3, 0.2, 0.3]))
        assert world.step_until_settled(tolerance_m=1e-3, timeout_s=3.0) is not None


# ---------------------------------------------------------------- meshes


def _with_mesh(filename: str) -> str:
    """The five-axis arm with the upper arm's visual drawn from `filename`."""
    text = FIVE_AXIS.read_text()
    box = (
        '<visual><origin xyz="0 0 0.14"/><geometry><box size="0.05 0.05 0.28"/></geometry></visual>'
    )
    assert text.count(box) == 1
    return text.replace(
        box,
        f'<visual><origin xyz="0 0 0.14"/><geometry><mesh filename="{filename}"/></geometry></visual>',
    )


def test_a_mesh_of_a_format_pybullet_does_not_read_is_replaced_by_a_primitive(tmp_path, caplog):
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "upper_arm.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 0\nend_header\n"
    )
    text = _with_mesh("meshes/upper_arm.ply")
    loadable, missing = urdf_meshes.loadable_urdf(text, tmp_path)
    assert missing == ["meshes/upper_arm.ply"]
    assert ".ply" not in loadable and "capsule" in loadable
    # The world loads it the same way, with one warning naming the file.
    path = tmp_path / "arm.urdf"
    path.write_text(text)
    caplog.set_level(logging.WARNING, logger=LOGGER)
    with SpatialArmWorld(settings(path)) as world:
        assert world.dof == 5
    warned = warnings_of(caplog)
    assert len(warned) == 1 and "meshes/upper_arm.ply" in warned[0]


def test_a_mesh_through_pinnbot_package_path_is_kept_with_its_absolute_path(
    tmp_path, no_package_path, caplog
):
    mesh = tmp_path / "pkgname" / "meshes" / "x.obj"
    mesh.parent.mkdir(parents=True)
    mesh.write_text(TINY_OBJ)
    text = _with_mesh("package://pkgname/meshes/x.obj")
    loadable, missing = urdf_meshes.loadable_urdf(text, None)
    assert missing == ["package://pkgname/meshes/x.obj"]  # not resolvable without the path
    no_package_path.setenv("PINNBOT_URDF_PACKAGE_PATH", str(tmp_path))
    loadable, missing = urdf_meshes.loadable_urdf(text, None)
    assert missing == []
    assert f'filename="{mesh.resolve()}"' in loadable and "package://" not in loadable
    # PyBullet reads it from there: the world loads without a mesh warning.
    path = tmp_path / "elsewhere" / "arm.urdf"
    path.parent.mkdir()
    path.write_text(text)
    caplog.set_level(logging.WARNING, logger=LOGGER)
    with SpatialArmWorld(settings(path)) as world:
        shapes = world.client.getVisualShapeData(world.body)
        assert any(str(mesh).encode() in shape[4] for shape in shapes)
    assert warnings_of(caplog) == []


def test_meshes_resolve_against_the_file_even_if_the_arm_came_from_the_bus_first(tmp_path, caplog):
    """The registry keeps the first registration of a key; one from a description has no folder.
    The world still resolves the file's relative meshes against the file's own folder."""
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "upper_arm.obj").write_text(TINY_OBJ)
    text = _with_mesh("meshes/upper_arm.obj") + "<!-- described before it was loaded -->\n"
    path = tmp_path / "arm.urdf"
    path.write_text(text)
    mount = arms.camera_mount(camera_offset(text, "tool0", tmp_path), 0.0)  # as sim_robot mounts it
    described = arms.register_described(
        arms.urdf_key(text, "tool0", mount), text, "tool0", mount.tolist()
    )
    assert described.base_dir is None
    caplog.set_level(logging.WARNING, logger=LOGGER)
    with SpatialArmWorld(settings(path)) as world:
        assert world.arm_name == described.key
        shapes = world.client.getVisualShapeData(world.body)
        assert any(
            str((tmp_path / "meshes" / "upper_arm.obj").resolve()).encode() in shape[4]
            for shape in shapes
        )
    assert warnings_of(caplog) == []


# ---------------------------------------------------------------- the bundled arms' files, as any

PANDA = Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"


def test_pybullets_panda_given_as_a_users_urdf_loads_every_mesh_and_renders_light(caplog):
    """PyBullet's Panda names its meshes `package://meshes/...` (no such package): they resolve
    beside the file, as PyBullet reads them, so nothing is drawn as a primitive; its visual meshes
    of 0.7–1 MB are drawn from its collision meshes, and its placeholder inertias (0.1 kg·m² on
    every link) give way to PyBullet's estimate, each with the one warning that says so."""
    text, missing = urdf_meshes.loadable_urdf(PANDA.read_text(), PANDA.parent)
    assert missing == [] and "package://" not in text
    assert "meshes/visual/link1.obj" not in text and "meshes/collision/link1.obj" in text
    assert "meshes/visual/finger.obj" in text  # 65 kB: kept
    caplog.set_level(logging.WARNING, logger=LOGGER)
    with SpatialArmWorld(settings(PANDA, tip="panda_hand")) as world:
        assert world.dof == 7 and not world.tuning.inertia_from_file
        world.reset_joints(world.tuning.ready_pose)
        world.render()  # light: the heavy visual meshes were left out above
        fingers = [world.client.getJointState(world.body, j)[0] for j in world.passive]
        assert len(fingers) == 2 and np.all(np.abs(fingers) < 1e-3)  # held closed
    warned = warnings_of(caplog)
    assert len(warned) == 1 and "placeholder" in warned[0], warned


def test_a_heavy_visual_mesh_is_drawn_from_the_collision_geometry(tmp_path):
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "heavy.obj").write_text(TINY_OBJ + "# padding\n" * 60_000)  # > 512 kB
    (tmp_path / "meshes" / "light.obj").write_text(TINY_OBJ)
    ET = urdf_meshes.ET

    def with_visual(filename: str) -> tuple[str, str]:
        """The five-axis arm with a visual mesh added to its first link that has collisions."""
        robot = ET.fromstring(FIVE_AXIS.read_text())
        link = robot.find("link[collision]")
        geometry = ET.SubElement(ET.SubElement(link, "visual"), "geometry")
        ET.SubElement(geometry, "mesh", filename=filename)
        return ET.tostring(robot, encoding="unicode"), link.get("name")

    text, name = with_visual("meshes/heavy.obj")
    loadable, missing = urdf_meshes.loadable_urdf(text, tmp_path)
    assert missing == [] and "heavy.obj" not in loadable
    drawn = ET.fromstring(loadable).find(f"link[@name='{name}']")
    collisions = [ET.tostring(c.find("geometry")) for c in drawn.findall("collision")]
    assert [ET.tostring(v.find("geometry")) for v in drawn.findall("visual")] == collisions != []
    text, _ = with_visual("meshes/light.obj")
    assert str(tmp_path / "meshes" / "light.obj") in urdf_meshes.loadable_urdf(text, tmp_path)[0]
