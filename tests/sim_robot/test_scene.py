"""Scene variety: object shapes and colours, table textures and light (real PyBullet DIRECT)."""

import cv2
import numpy as np
import pytest
from pydantic import ValidationError

from services.common.messages import PlaceObjectRequest, SceneAppearance
from services.perception.camera_model import project
from services.sim_robot.config import SimRobotSettings
from services.sim_robot.planar_world import ArmWorld
from services.sim_robot.scene import texture_image

Q = np.array([0.4, 1.1])


def pixel_of(world, offset):
    """Where the camera sees camera-frame (x, y) `offset` on the table: (column, row) indices."""
    u, v = project(np.array(offset), world.intrinsics)
    return round(u), round(v)


@pytest.mark.parametrize(
    "body,field",
    [
        ({"position": [0.5, 0.1], "shape": "cone"}, "shape"),
        ({"position": [0.5, 0.1], "color": [1.2, 0, 0]}, "color"),
        ({"position": [0.5, 0.1], "color": [0.5, 0.5]}, "color"),
        ({"position": [0.5, 0.1], "color": [0.5, float("nan"), 0]}, "color"),
    ],
)
def test_a_bad_shape_or_colour_is_refused_naming_the_field(body, field):
    with pytest.raises(ValidationError) as exc:
        PlaceObjectRequest.model_validate(body)
    assert exc.value.errors()[0]["loc"][0] == field


def test_a_placement_without_shape_or_colour_is_todays_red_sphere():
    request = PlaceObjectRequest.model_validate({"position": [0.5, 0.1]})
    assert request.shape == "sphere" and request.color == [1.0, 0.0, 0.0]
    assert SceneAppearance().table_texture == "plain"
    with pytest.raises(ValidationError):
        SceneAppearance(light_direction=[0.0, 0.0, 0.0])


def test_each_shape_shows_in_its_colour_where_it_lies_and_differs_in_outline():
    outline = {}
    with ArmWorld(SimRobotSettings(watchdog_s=0)) as world:
        world.reset_joints(Q)
        for shape, colour in (
            ("sphere", [0.0, 0.0, 1.0]),
            ("cube", [0.0, 1.0, 0.0]),
            ("cylinder", [1.0, 1.0, 0.0]),
        ):
            placed = world.place_object(
                world.arm.camera_to_world(np.array([0.03, -0.02]), Q), shape=shape, color=colour
            )
            assert placed.shape == shape and placed.color == colour
            assert [o.shape for o in world.scene_state().objects] == [shape]
            rgb, _ = world.render()
            world.remove_object(placed.object_id)
            u, v = pixel_of(world, [0.03, -0.02])
            centre = rgb[v, u].astype(int)
            expected = (np.array(colour) * 255).astype(int)
            assert np.abs(centre - expected).max() < 60, (
                f"{shape}: {centre} at its centre, not {expected}"
            )
            table = np.array([199, 199, 194])
            mask = (np.abs(rgb.astype(int) - table).max(axis=2) > 40).astype(np.uint8)
            points = cv2.findNonZero(mask)
            (_, _), (w, h), _ = cv2.minAreaRect(points)
            outline[shape] = (max(w, h) / min(w, h), len(points) / (w * h))
    # (elongation, fill of the tightest rectangle): the bar is long, the cube fills its square.
    assert outline["cylinder"][0] > 2.0 and outline["sphere"][0] < 1.3 and outline["cube"][0] < 1.3
    assert outline["cube"][1] > outline["sphere"][1] + 0.03, outline


def test_texture_and_light_change_the_image_and_the_scene_reports_them():
    with ArmWorld(SimRobotSettings(watchdog_s=0)) as world:
        world.reset_joints(Q)
        plain, _ = world.render()
        world.set_appearance(SceneAppearance(table_texture="checker", texture_seed=4))
        checker, _ = world.render()
        assert (
            checker.reshape(-1, 3).std(axis=0).max() > 20 > plain.reshape(-1, 3).std(axis=0).max()
        )
        dim = SceneAppearance(
            light_ambient=0.2, light_intensity=0.2, light_direction=[1.0, 0.0, 1.0]
        )
        world.set_appearance(dim)
        darker, _ = world.render()
        assert darker.mean() < 0.6 * plain.mean()
        assert world.scene_state().appearance == dim


def test_textured_table_from_settings_and_textures_are_reproducible():
    assert np.array_equal(texture_image("wood", 7), texture_image("wood", 7))
    assert not np.array_equal(texture_image("noise", 1), texture_image("noise", 2))
    with ArmWorld(SimRobotSettings(watchdog_s=0, table_texture="stripes", texture_seed=3)) as world:
        assert world.scene_state().appearance.table_texture == "stripes"
        rgb, _ = world.render()
        assert rgb.reshape(-1, 3).std(axis=0).max() > 20
