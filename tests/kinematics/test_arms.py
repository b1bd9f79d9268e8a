"""The arms a process knows by key: bundled by name, a user's URDF once registered (from its file
or from a robot description), its key stable across processes and sensitive to what makes the arm.

Real URDFs (tests/data/arms); the registry is per process, so every test that needs an arm
unknown to it makes its own text (a comment with a fresh uuid changes the key, not the chain)."""

import json
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np
import pytest

from services.kinematics import arms, tool_camera, tool_extent
from services.kinematics.spatial_ik import SpatialIK
from services.kinematics.tool_extent import camera_offset
from services.kinematics.urdf import BUNDLED, bundled_urdf_path
from services.kinematics.urdf_arm import chain_record

ROOT = Path(__file__).resolve().parents[2]
SIX_AXIS = ROOT / "tests" / "data" / "arms" / "six_axis_arm.urdf"
MOUNT = arms.camera_mount(camera_offset(SIX_AXIS.read_text(), "tool0", SIX_AXIS.parent), 0.0)
"""The six-axis arm's default mount: just beyond what its tool0 carries (`tool_extent`)."""


def fresh_text() -> str:
    """The six-axis arm's URDF, made a text no test registered before."""
    return SIX_AXIS.read_text() + f"<!-- {uuid.uuid4().hex} -->\n"


def test_bundled_arms_are_known_by_name_with_their_camera_mount():
    for name in ("kuka_iiwa", "franka_panda"):
        model = arms.get(name)
        assert model.key == name and model.bundled and model.urdf == ""
        # Mounted as any URDF arm is by default: on the tool axis, just beyond what the tip carries.
        path = bundled_urdf_path(name)
        offset = tool_extent.camera_offset(path.read_text(), BUNDLED[name][1], path.parent)
        assert np.array_equal(model.camera_in_tip, arms.camera_mount(offset, 0.0))
        assert model.camera_in_tip @ model.tip_in_camera == pytest.approx(np.eye(4), abs=1e-12)
        assert arms.is_spatial(name)
    assert arms.get("kuka_iiwa") is arms.get("kuka_iiwa")
    assert arms.get("kuka_iiwa").chain.dof == 7


def test_an_unknown_name_is_refused_naming_arm():
    with pytest.raises(ValueError, match=r"^arm: unknown 'ur5'") as refused:
        arms.get("ur5")
    assert "kuka_iiwa" in str(refused.value)
    assert not arms.is_spatial("planar2r") and not arms.is_spatial("urdf-xyz")


def test_a_urdf_arm_is_unknown_before_registration_and_known_after():
    text = fresh_text()
    key = arms.urdf_key(text, "tool0", MOUNT)
    assert arms.URDF_KEY.match(key) and arms.is_spatial(key)
    with pytest.raises(
        ValueError, match=rf"^arm: {key} is a URDF arm this process has not been described"
    ):
        arms.get(key)
    model = arms.register_urdf(text, "tool0", base_dir=SIX_AXIS.parent)
    assert model.key == key and not model.bundled
    assert arms.get(key) is model
    assert model.urdf == text and model.base_dir == SIX_AXIS.parent
    assert model.chain.tip == "tool0" and model.chain.dof == 6
    assert np.array_equal(model.camera_in_tip, MOUNT)
    # Registering the same arm again answers the arm already known.
    assert arms.register_urdf(text, "tool0") is model


def test_the_key_is_the_same_for_the_same_text_tip_and_mount():
    text = SIX_AXIS.read_text()
    key = arms.urdf_key(text, "tool0", MOUNT)
    assert arms.urdf_key(text, "tool0", MOUNT.copy()) == key
    assert arms.urdf_key(text, "tool0", MOUNT + 1e-12) == key  # rounded to 1e-9
    assert arms.register_urdf(text, "tool0").key == key


def test_the_key_does_not_depend_on_the_process():
    text = SIX_AXIS.read_text()
    here = arms.register_urdf(text, "tool0").key
    code = (
        "import sys; from pathlib import Path; from services.kinematics import arms; "
        "print(arms.register_urdf(Path(sys.argv[1]).read_text(), 'tool0').key)"
    )
    # Another process, another hash seed: the key is a sha256, not Python's hash.
    for seed in ("1", "2"):
        done = subprocess.run(
            [sys.executable, "-c", code, str(SIX_AXIS)],
            cwd=ROOT,
            check=False,
            capture_output=True,
            text=True,
            timeout=60,
            env={"PYTHONHASHSEED": seed, "PATH": "/usr/bin:/bin"},
        )
        assert done.returncode == 0, done.stderr
        assert done.stdout.split()[-1] == here


def test_the_key_changes_with_the_tip_the_camera_offset_or_one_character():
    text = SIX_AXIS.read_text()
    key = arms.urdf_key(text, "tool0", MOUNT)
    assert arms.urdf_key(text, "ee_link", MOUNT) != key
    assert arms.urdf_key(text, "tool0", arms.camera_mount(MOUNT[2, 3] + 0.01, 0.0)) != key
    assert arms.urdf_key(text, "tool0", arms.camera_mount(MOUNT[2, 3], 0.1)) != key
    # One character: the elbow's origin 0.425 -> 0.426.
    assert text.count('xyz="0 -0.1197 0.425"') == 1
    edited = text.replace('xyz="0 -0.1197 0.425"', 'xyz="0 -0.1197 0.426"')
    assert sum(a != b for a, b in zip(text, edited)) == 1
    assert arms.urdf_key(edited, "tool0", MOUNT) != key
    # The same through register_urdf: another tip or offset is another arm.
    registered = {
        arms.register_urdf(text, "tool0").key,
        arms.register_urdf(text, "ee_link").key,
        arms.register_urdf(text, "tool0", camera_offset_m=0.08).key,
        arms.register_urdf(edited, "tool0").key,
    }
    assert len(registered) == 4


def test_register_described_checks_the_key_and_mount():
    text = fresh_text()
    key = arms.urdf_key(text, "tool0", MOUNT)
    other_key = arms.urdf_key(text, "ee_link", MOUNT)
    with pytest.raises(ValueError, match=rf"^arm: {other_key} is not the key"):
        arms.register_described(other_key, text, "tool0", MOUNT.tolist())
    with pytest.raises(ValueError, match=rf"^arm: {key} is not the key"):
        arms.register_described(key, text, "tool0", arms.camera_mount(0.07, 0.0).tolist())
    with pytest.raises(ValueError, match="^camera_in_tip: expected a finite 4×4 matrix"):
        arms.register_described(key, text, "tool0", MOUNT[:3].tolist())
    with pytest.raises(ValueError, match="^arm: "):
        arms.get(key)  # none of the refused descriptions was registered
    described = arms.register_described(key, text, "tool0", MOUNT.tolist())
    assert described.key == key and arms.get(key) is described
    assert described.base_dir is None  # from the bus: no file to resolve meshes against
    from_file = arms.register_urdf(SIX_AXIS.read_text(), "tool0")
    assert chain_record(described.chain) == chain_record(from_file.chain)
    assert np.array_equal(described.camera_in_tip, MOUNT)


def test_register_described_refuses_a_mismatch_for_an_arm_already_known_too():
    """Whether this process registered the arm first or not, an altered description is refused."""
    text = fresh_text()
    known = arms.register_urdf(text, "tool0")
    with pytest.raises(ValueError, match=rf"^arm: {known.key} is not the key"):
        arms.register_described(known.key, text, "tool0", arms.camera_mount(0.07, 0.0).tolist())
    with pytest.raises(ValueError, match=rf"^arm: {known.key} is not the key"):
        arms.register_described(known.key, text + " ", "tool0", MOUNT.tolist())
    assert arms.register_described(known.key, text, "tool0", MOUNT.tolist()) is known


def test_register_described_of_a_bundled_arm_is_the_bundled_arm():
    assert arms.register_described("kuka_iiwa", "", "", []) is arms.get("kuka_iiwa")


def test_the_description_round_trips_through_json():
    text = fresh_text()
    model = arms.register_urdf(text, "tool0")
    wire = json.loads(
        json.dumps(
            {"urdf": model.urdf, "tip": model.chain.tip, "mount": model.camera_in_tip.tolist()}
        )
    )
    assert arms.urdf_key(wire["urdf"], wire["tip"], wire["mount"]) == model.key


def test_tool_camera_works_for_a_registered_urdf_arm():
    model = arms.register_urdf(SIX_AXIS.read_text(), "tool0")
    arm = model.key
    q = np.array([0.3, -1.2, 1.4, -1.8, -1.57, 0.4])
    eye, rotation = tool_camera.camera_pose(arm, q)
    pose = model.chain.fk(q) @ model.camera_in_tip
    assert eye == pytest.approx(pose[:3, 3], abs=1e-12) and rotation == pytest.approx(
        pose[:3, :3], abs=1e-12
    )
    # The camera on the tool axis, 2 cm beyond the stand-ins of the wrist's missing meshes
    # (a capsule of radius 4 cm, `tool_extent`), looking along it.
    tip = model.chain.fk(q)
    assert eye == pytest.approx(tip[:3, 3] + 0.06 * tip[:3, 2], abs=1e-9)
    assert rotation[:, 2] == pytest.approx(-tip[:3, 2], abs=1e-12)
    with pytest.raises(ValueError, match=f"q: {arm} has 6 joints, got 5"):
        tool_camera.camera_pose(arm, q[:5])

    target_eye, yaw = np.array([0.45, -0.2, 0.3]), 0.7
    tip_target = tool_camera.tip_pose_for_camera(arm, target_eye, yaw)
    looking = tip_target @ model.camera_in_tip
    assert looking == pytest.approx(tool_camera.looking_down(target_eye, yaw), abs=1e-12)
    assert looking[:3, 2] == pytest.approx([0, 0, 1], abs=1e-12)  # camera z up: looking down
    solution = SpatialIK(model.chain).solve(tip_target, rng=np.random.default_rng(0))
    assert solution.ok
    eye, rotation = tool_camera.camera_pose(arm, solution.q)
    assert eye == pytest.approx(target_eye, abs=1e-4)
    assert rotation[:, 2] == pytest.approx([0, 0, 1], abs=1e-4)
    assert tool_camera.camera_yaw(rotation) == pytest.approx(yaw, abs=1e-4)
    assert tool_camera.camera_depth(eye, rotation) == pytest.approx(0.3, abs=1e-4)


def test_tool_camera_refuses_an_arm_not_registered():
    key = arms.urdf_key(fresh_text(), "tool0", MOUNT)
    with pytest.raises(ValueError, match="^arm: "):
        tool_camera.camera_pose(key, np.zeros(6))
    with pytest.raises(ValueError, match="^arm: "):
        tool_camera.tip_pose_for_camera(key, [0.4, 0.0, 0.3], 0.0)
