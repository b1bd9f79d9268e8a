"""Pure tier: how far what an arm's tip carries reaches along the tool axis (`tool_extent`), which
places its camera by default."""

import math
import struct
from pathlib import Path

import numpy as np
import pytest

from services.kinematics import arms
from services.kinematics.tool_extent import (
    CLEARANCE_M,
    STAND_IN_RADIUS_M,
    camera_offset,
    carried_extent,
    mesh_vertices,
)

ARM = """<robot name="carrier">
  <link name="base"/>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="flange"/>
    <origin xyz="0 0 0.3"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="10" velocity="1"/>
  </joint>
  <link name="flange">
    <!-- 0.12 m up the flange: 0.02 m beyond the hand frame, which sits 0.1 m up it -->
    <visual><origin xyz="0 0 0.06"/><geometry><box size="0.05 0.05 0.12"/></geometry></visual>
  </link>
  <joint name="hand_joint" type="fixed">
    <parent link="flange"/><child link="hand"/><origin xyz="0 0 0.1"/>
  </joint>
  <link name="hand">
    <collision><origin xyz="0 0 0.01"/><geometry><box size="0.04 0.04 0.02"/></geometry></collision>
  </link>
  <joint name="bracket_joint" type="fixed">
    <parent link="hand"/><child link="bracket"/><origin xyz="0 0 0.03"/>
  </joint>
  <link name="bracket">
    <visual><geometry><cylinder radius="0.01" length="0.02"/></geometry></visual>
  </link>
  <joint name="finger_joint" type="prismatic">
    <parent link="hand"/><child link="finger"/>
    <origin xyz="0 0 0.05"/><axis xyz="0 0 1"/>
    <!-- held at its lower limit, 1 cm out: 0 is outside the range -->
    <limit lower="0.01" upper="0.04" effort="10" velocity="0.1"/>
  </joint>
  <link name="finger">
    <visual><geometry><sphere radius="0.005"/></geometry></visual>
  </link>
  EXTRA
</robot>
"""
FINGERTIP_M = 0.05 + 0.01 + 0.005
"""The farthest carried point of `ARM` along the hand's z: the finger's sphere at its hold."""


def arm(extra: str = "") -> str:
    return ARM.replace("EXTRA", extra)


def on_a_fixed_link(geometry: str, z: float = 0.0, rpy: str = "0 0 0") -> str:
    return f"""<joint name="tool_joint" type="fixed">
    <parent link="hand"/><child link="tool"/><origin xyz="0 0 {z}" rpy="{rpy}"/>
  </joint>
  <link name="tool"><visual><geometry>{geometry}</geometry></visual></link>"""


def test_the_extent_is_the_farthest_carried_point_along_the_tool_axis():
    # The flange's box behind the tip (0.02 m), the hand's own box, the bracket's cylinder
    # (0.04 m) and the finger held 1 cm out (0.065 m): the finger is the farthest.
    assert carried_extent(arm(), "hand", None) == pytest.approx(FINGERTIP_M, abs=1e-12)
    assert camera_offset(arm(), "hand", None) == pytest.approx(FINGERTIP_M + CLEARANCE_M, abs=1e-12)


def test_geometry_before_the_last_moving_joint_does_not_count():
    # With the flange as the tip, everything beyond it counts (the hand sits 0.1 m up it), but a
    # box on the base (behind joint 1, which moves the flange) never does.
    base_box = '<link name="base"><visual><origin xyz="0 0 2"/><geometry><box size="1 1 1"/></geometry></visual></link>'
    text = arm().replace('<link name="base"/>', base_box)
    assert carried_extent(text, "flange", None) == pytest.approx(0.1 + FINGERTIP_M, abs=1e-12)


def test_a_tip_frame_on_a_link_counts_that_links_geometry_turned_into_its_frame():
    # A frame turned upside down 0.2 m up the hand: along its z lie the hand and the flange it is
    # fixed to, whose box starts 0.1 m below the hand frame: 0.3 m.
    text = arm(on_a_fixed_link('<box size="0.01 0.01 0.01"/>', 0.2, rpy=f"{math.pi} 0 0"))
    assert carried_extent(text, "tool", None) == pytest.approx(0.3, abs=1e-9)


@pytest.mark.parametrize("kind", ["stl_binary", "stl_ascii", "obj", "dae"])
def test_meshes_count_by_their_vertices_scale_and_unit(tmp_path, kind):
    vertices = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.05], [0.0, 0.02, 0.1]])
    path = write_mesh(tmp_path, kind, vertices)
    got = mesh_vertices(path)
    assert got is not None and np.max(got[:, 2]) == pytest.approx(0.1, abs=1e-6)
    # Scaled by 2 and placed 0.3 m up the hand: 0.5 m.
    text = arm(on_a_fixed_link(f'<mesh filename="{path.name}" scale="2 2 2"/>', 0.3))
    assert carried_extent(text, "hand", tmp_path) == pytest.approx(0.5, abs=1e-6)


def test_a_mesh_that_cannot_be_found_or_read_counts_as_its_stand_in_capsule(tmp_path):
    (tmp_path / "broken.stl").write_bytes(b"solid nothing useful")
    for filename in ("missing.stl", "broken.stl", "package://nowhere/meshes/x.dae"):
        text = arm(on_a_fixed_link(f'<mesh filename="{filename}"/>', 0.2))
        # The capsule sim_robot draws: at the link frame, radius at most STAND_IN_RADIUS_M.
        assert carried_extent(text, "hand", tmp_path) == pytest.approx(0.2 + STAND_IN_RADIUS_M)


def test_a_urdf_arm_and_a_bundled_one_get_the_default_mount_an_explicit_offset_overrides():
    text = arm() + f"<!-- {__name__} -->"
    model = arms.register_urdf(text, "hand")
    assert model.camera_in_tip[:3, 3] == pytest.approx([0, 0, FINGERTIP_M + CLEARANCE_M])
    assert model.camera_in_tip[:3, 2] == pytest.approx([0, 0, -1])  # looking along the tool
    explicit = arms.register_urdf(text, "hand", camera_offset_m=0.3)
    assert explicit.key != model.key and explicit.camera_in_tip[2, 3] == 0.3


def write_mesh(folder: Path, kind: str, vertices: np.ndarray) -> Path:
    """One triangle of `vertices` (3, 3) in the format `kind` names (a .dae in millimetres)."""
    if kind == "stl_binary":
        path = folder / "tri.stl"
        body = struct.pack("<3f", 0, 0, 1) + struct.pack("<9f", *vertices.ravel()) + b"\0\0"
        path.write_bytes(b"\0" * 80 + struct.pack("<I", 1) + body)
    elif kind == "stl_ascii":
        path = folder / "tri.stl"
        rows = "\n".join(f"vertex {x} {y} {z}" for x, y, z in vertices)
        path.write_text(
            f"solid tri\nfacet normal 0 0 1\nouter loop\n{rows}\nendloop\nendfacet\nendsolid tri\n"
        )
    elif kind == "obj":
        path = folder / "tri.obj"
        rows = "\n".join(f"v {x} {y} {z}" for x, y, z in vertices)
        path.write_text(f"# one triangle\n{rows}\nvn 0 0 1\nf 1 2 3\n")
    else:
        path = folder / "tri.dae"
        millimetres = " ".join(f"{v * 1000:g}" for v in vertices.ravel())
        path.write_text(
            '<?xml version="1.0"?>\n'
            '<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">'
            '<asset><unit meter="0.001" name="millimetre"/></asset>'
            '<library_geometries><geometry id="g"><mesh>'
            f'<source id="g-pos"><float_array id="g-pos-a" count="9">{millimetres}</float_array></source>'
            '<source id="g-normals"><float_array id="g-n-a" count="3">0 0 1000</float_array></source>'
            '<vertices id="g-v"><input semantic="POSITION" source="#g-pos"/></vertices>'
            "</mesh></geometry></library_geometries></COLLADA>"
        )
    return path
