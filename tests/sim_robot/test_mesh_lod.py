"""A heavy STL visual is drawn from a lighter cached copy: the copy keeps the shape within one
grid cell, reads back in PyBullet, and the physics keeps the file's own mesh."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pybullet
import pytest

from services.sim_robot import mesh_lod
from services.sim_robot.urdf_meshes import HEAVY_VISUAL_BYTES, loadable_urdf

RADIUS_M = 0.05


def sphere_triangles(rings: int = 256, segments: int = 256) -> np.ndarray:
    """A UV sphere of `RADIUS_M`, (N, 3, 3): 2·rings·segments triangles (poles included)."""
    theta = np.linspace(0.0, math.pi, rings + 1)
    phi = np.linspace(0.0, 2 * math.pi, segments + 1)
    grid = (
        np.stack(
            [
                np.outer(np.sin(theta), np.cos(phi)),
                np.outer(np.sin(theta), np.sin(phi)),
                np.outer(np.cos(theta), np.ones_like(phi)),
            ],
            axis=-1,
        )
        * RADIUS_M
    )
    a, b = grid[:-1, :-1], grid[1:, :-1]
    c, d = grid[1:, 1:], grid[:-1, 1:]
    return np.concatenate(
        [
            np.stack([a, b, c], axis=-2).reshape(-1, 3, 3),
            np.stack([a, c, d], axis=-2).reshape(-1, 3, 3),
        ]
    )


def binary_stl(triangles: np.ndarray) -> bytes:
    record = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    rows = np.zeros(len(triangles), dtype=record)
    rows["v"] = triangles
    return b"\0" * 80 + np.uint32(len(triangles)).tobytes() + rows.tobytes()


def ascii_stl(triangles: np.ndarray) -> bytes:
    lines = ["solid part"]
    for t in triangles:
        lines += ["facet normal 0 0 0", "outer loop"]
        lines += [f"vertex {x} {y} {z}" for x, y, z in t]
        lines += ["endloop", "endfacet"]
    return ("\n".join(lines + ["endsolid part"]) + "\n").encode()


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("PINNBOT_MESH_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def test_binary_and_ascii_stl_read_the_same_triangles():
    triangles = sphere_triangles(6, 8)
    assert np.allclose(mesh_lod.read_stl(binary_stl(triangles)), triangles, atol=1e-7)
    assert np.allclose(mesh_lod.read_stl(ascii_stl(triangles)), triangles, atol=1e-12)
    with pytest.raises(ValueError, match="not an STL file"):
        mesh_lod.read_stl(b"<robot/>" * 20)


def test_the_lighter_copy_keeps_the_shape_within_one_cell_with_far_fewer_triangles(tmp_path, cache):
    triangles = sphere_triangles()
    source = tmp_path / "ball.stl"
    source.write_bytes(binary_stl(triangles))
    assert source.stat().st_size > HEAVY_VISUAL_BYTES
    lighter = mesh_lod.lighter_mesh(source)
    assert lighter.parent == cache and lighter.suffix == ".obj"
    vertices = np.array(
        [line.split()[1:] for line in lighter.read_text().splitlines() if line.startswith("v ")],
        dtype=float,
    )
    faces = [line for line in lighter.read_text().splitlines() if line.startswith("f ")]
    assert len(faces) < len(triangles) / 4
    cell = 2 * RADIUS_M / mesh_lod.CELLS
    assert np.all(np.abs(np.linalg.norm(vertices, axis=1) - RADIUS_M) < cell)
    assert np.allclose(vertices.min(axis=0), -RADIUS_M, atol=cell)
    assert np.allclose(vertices.max(axis=0), RADIUS_M, atol=cell)
    # Made once: the same file is answered from the cache.
    stamp = lighter.stat().st_mtime_ns
    assert mesh_lod.lighter_mesh(source) == lighter and lighter.stat().st_mtime_ns == stamp


def test_a_heavy_stl_visual_is_drawn_from_the_copy_and_collides_with_the_file(tmp_path, cache):
    (tmp_path / "ball.stl").write_bytes(binary_stl(sphere_triangles()))
    (tmp_path / "small.stl").write_bytes(binary_stl(sphere_triangles(6, 8)))
    inertial = '<inertial><mass value="1"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>'
    text = f"""<robot name="r">
      <link name="base">{inertial}
        <visual><geometry><mesh filename="ball.stl"/></geometry></visual>
        <collision><geometry><mesh filename="ball.stl"/></geometry></collision>
      </link>
      <joint name="j" type="revolute"><parent link="base"/><child link="tool"/>
        <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
      <link name="tool">{inertial}
        <visual><geometry><mesh filename="small.stl"/></geometry></visual>
      </link>
    </robot>"""
    loadable, missing = loadable_urdf(text, tmp_path)
    assert missing == []
    robot = ET.fromstring(loadable)
    drawn = [m.get("filename") for m in robot.findall("link/visual/geometry/mesh")]
    collided = [m.get("filename") for m in robot.findall("link/collision/geometry/mesh")]
    # The ball: its collision is as heavy as its visual, so it is drawn from the lighter copy.
    assert len(drawn) == 2 and drawn[0].startswith(str(cache)) and drawn[0].endswith(".obj")
    assert drawn[1] == str(tmp_path / "small.stl")  # light enough as it is
    assert collided == [str(tmp_path / "ball.stl")]
    path = tmp_path / "loadable.urdf"
    path.write_text(loadable)
    client = pybullet.connect(pybullet.DIRECT)
    try:
        body = pybullet.loadURDF(str(path), physicsClientId=client)
        shapes = pybullet.getVisualShapeData(body, physicsClientId=client)
        assert {s[4].decode() for s in shapes} == {drawn[0], drawn[1]}
    finally:
        pybullet.disconnect(client)
