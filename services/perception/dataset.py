"""Camera images rendered by the simulator itself, labelled with where the target is.

    python -m services.perception.dataset --n 20000 --seed 0 --out out/perception/train

Each sample: the planar arm at a random pose (the camera as sim_robot has it: `ArmWorld`, same
intrinsics, TinyRenderer), a target of `--target-shape` (a random colour) and distractors of the
other shapes (random colours, the target's among them) around it, a random table texture and a
random light. The label is the target's ground-truth pixel (u, v): its table point projected with
the camera's pose and intrinsics (sub-pixel, not a centroid of pixels), and `visible`: that point
lies inside the image. Reproducible: sample i depends only on (seed, i).

A `scenario` narrows the variety, for held-out benchmark sets (`bench.perception`):
    mixed        everything at random (training)
    objects      mixed on the plain table in today's light (a quick training set for tests)
    plain        today's scene: a red target sphere on the plain table, today's light
    light        the plain scene under another light (direction, intensity, ambient)
    distractors  the plain light and table, 2-4 distractors of other shapes in every colour
    texture      the target on a textured table
    partial      the target's centre within one object radius of the image border
    absent       no target in view (distractors may be)

Written as `images.npy` (N×H×W×3 uint8, memory-mappable) and `labels.npz` (pixel, visible,
position: camera-frame (x, y) in metres, and the intrinsics).
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from services.common.messages import ObjectShape, SceneAppearance
from services.perception.camera_model import back_project, project
from services.sim_robot.camera import CameraSpec
from services.sim_robot.config import SimRobotSettings
from services.sim_robot.planar_world import ArmWorld
from services.sim_robot.scene import object_visual, texture_colours

SHAPES: tuple[ObjectShape, ...] = ("sphere", "cube", "cylinder")
SCENARIOS = ("mixed", "objects", "plain", "light", "distractors", "texture", "partial", "absent")
TEXTURES = ("checker", "stripes", "noise", "wood")
POOL = 4
"""Bodies of each shape kept in the world and moved into view as needed (creating and removing
bodies for each image would grow PyBullet's tables)."""
AWAY = [50.0, 50.0, -5.0]
"""Where an unused body waits: far off the table, out of every view."""
PALETTE = np.array(
    [
        [1, 0, 0],
        [0, 0, 1],
        [0, 1, 0],
        [1, 1, 0],
        [1, 0, 1],
        [0, 1, 1],
        [1, 0.5, 0],
        [1, 1, 1],
        [0.1, 0.1, 0.1],
    ]
)
"""Saturated colours drawn half the time (the rest are any RGB)."""
PROGRESS_EVERY = 50
"""Images between two calls of `generate`'s progress callback (about 0.6 s)."""


@dataclass(frozen=True)
class DatasetConfig:
    n: int = 1000
    seed: int = 0
    scenario: str = "mixed"
    target_shape: ObjectShape = "sphere"
    texture_seeds: tuple[int, int] = (0, 48)
    """[first, last) seeds of the table textures; held-out sets use others than training's
    (`bench.perception` 100-116, the training command's calibration 200-216). 8 seeds (4 × 8
    textures) left the CNN at 94.8 % on unseen textures; 48 give it 192 to learn from."""
    textured: float = 0.6
    """`mixed`: how often the table is textured."""
    camouflaged: float = 0.35
    """`mixed`, textured table: how often the target takes one of the texture's own colours (the
    hard case: a red sphere on a red-and-white checker of about its size)."""
    image_size: int = 128


class SceneSampler:
    """One ArmWorld whose pooled bodies are arranged per sample; `render(i)` → (rgb, label)."""

    def __init__(self, config: DatasetConfig) -> None:
        if config.scenario not in SCENARIOS:
            raise ValueError(f"scenario: one of {', '.join(SCENARIOS)}, not {config.scenario!r}")
        self.config = config
        size = config.image_size
        self.world = ArmWorld(SimRobotSettings(watchdog_s=0, image_width=size, image_height=size))
        self.k = self.world.intrinsics
        c = self.world.client
        radius = self.world.settings.object_radius_m
        self.radius_px = radius * self.k.fx / self.k.depth
        self.pool: dict[str, list[tuple[int, list[float], list[float]]]] = {}
        for shape in SHAPES:
            visual, offset, orientation = object_visual(c, shape, radius, [1.0, 0.0, 0.0])
            bodies = [
                c.createMultiBody(baseMass=0, baseVisualShapeIndex=visual, basePosition=AWAY)
                for _ in range(POOL)
            ]
            self.pool[shape] = [(b, offset, orientation) for b in bodies]

    def close(self) -> None:
        self.world.close()

    def _colour(self, rng: np.random.Generator) -> list[float]:
        if rng.random() < 0.5:
            return PALETTE[rng.integers(len(PALETTE))].astype(float).tolist()
        return rng.uniform(0.0, 1.0, 3).tolist()

    def _appearance(self, rng: np.random.Generator, light: bool, texture: bool) -> SceneAppearance:
        kw = {}
        if light:
            tilt, heading = rng.uniform(0, np.radians(70)), rng.uniform(0, 2 * np.pi)
            kw.update(
                light_direction=[
                    np.sin(tilt) * np.cos(heading),
                    np.sin(tilt) * np.sin(heading),
                    np.cos(tilt),
                ],
                light_intensity=rng.uniform(0.0, 0.9),
                light_ambient=rng.uniform(0.3, 1.0),
            )
        if texture:
            lo, hi = self.config.texture_seeds
            kw.update(
                table_texture=TEXTURES[rng.integers(len(TEXTURES))],
                texture_seed=int(rng.integers(lo, hi)),
            )
        return SceneAppearance(**kw)

    def _plan(self, rng: np.random.Generator):
        """(target colour or None, [(shape, colour)] distractors, appearance, target offset mode)."""
        s = self.config.scenario
        red = [1.0, 0.0, 0.0]
        if s in ("mixed", "objects"):
            present = rng.random() < 0.85
            n_distractors = int(rng.integers(0, 5))
            colour = self._colour(rng) if rng.random() < 0.8 else red
            varied = s == "mixed"
            appearance = self._appearance(
                rng,
                light=varied and rng.random() < 0.6,
                texture=varied and rng.random() < self.config.textured,
            )
            if appearance.table_texture != "plain" and rng.random() < self.config.camouflaged:
                own = texture_colours(appearance.texture_seed)[int(rng.integers(2))]
                colour = np.clip(own + rng.normal(0.0, 0.05, 3), 0.0, 1.0).tolist()
            mode = "partial" if rng.random() < 0.15 else "inside"
        else:
            present = s != "absent"
            n_distractors = int(rng.integers(2, 5)) if s in ("distractors", "absent") else 0
            colour = red
            appearance = self._appearance(rng, light=s == "light", texture=s == "texture")
            mode = "partial" if s == "partial" else "inside"
        others = [x for x in SHAPES if x != self.config.target_shape]
        distractors = []
        for i in range(n_distractors):
            # In every colour, the target's own among them (one in three, and always the first
            # of the `distractors` set): a colour threshold cannot tell them apart.
            same = (s == "distractors" and i == 0) or rng.random() < 0.33
            distractors.append(
                (others[rng.integers(len(others))], list(colour) if same else self._colour(rng))
            )
        return (colour if present else None), distractors, appearance, mode

    def _offset(self, rng: np.random.Generator, mode: str) -> np.ndarray:
        """Camera-frame (x, y) of the target: anywhere in view, or its centre near the border."""
        k, r = self.k, self.radius_px
        if mode == "inside":
            u, v = (
                rng.uniform(-0.5 + r, k.width - 0.5 - r),
                rng.uniform(-0.5 + r, k.height_px - 0.5 - r),
            )
        else:
            along, inset = rng.uniform(-0.5, k.width - 0.5), rng.uniform(-0.5, -0.5 + r)
            side = rng.integers(4)
            u, v = [
                (inset, along),
                (k.width - 1 - inset, along),
                (along, inset),
                (along, k.height_px - 1 - inset),
            ][side]
        return back_project([u, v], k)

    def _free_spot(self, rng: np.random.Generator, taken: list[np.ndarray]) -> np.ndarray | None:
        """A camera-frame spot in (or just beyond) view at least 3 object radii from the others."""
        span = back_project(
            [[-0.5 - self.radius_px] * 2, [self.k.width + self.radius_px] * 2], self.k
        )
        lo, hi = span.min(axis=0), span.max(axis=0)
        for _ in range(20):
            spot = rng.uniform(lo, hi)
            if all(
                np.linalg.norm(spot - t) >= 3 * self.world.settings.object_radius_m for t in taken
            ):
                return spot
        return None

    def _to_world(self, offset: np.ndarray) -> np.ndarray:
        eye, rotation = self.world.camera_pose()
        down = eye[2]
        # The camera frame's x, y axes on the table plane (the camera looks straight down).
        return (
            eye + rotation[:, 0] * offset[0] + rotation[:, 1] * offset[1] - np.array([0, 0, down])
        )

    def _put(self, shape: str, slot: int, colour, offset: np.ndarray) -> None:
        body, shift, orientation = self.pool[shape][slot]
        x, y, _ = self._to_world(offset)
        c = self.world.client
        c.resetBasePositionAndOrientation(body, [x + shift[0], y + shift[1], shift[2]], orientation)
        c.changeVisualShape(body, -1, rgbaColor=[*colour, 1.0])

    def render(self, index: int) -> tuple[np.ndarray, np.ndarray, bool, np.ndarray]:
        """(rgb, pixel (u, v), visible, camera-frame (x, y)) of sample `index`."""
        rng = np.random.default_rng([self.config.seed, index])
        lower, upper = (np.array(b) for b in zip(*self.world.settings.joint_limits))
        q = rng.uniform(lower, upper)
        q[1] = np.sign(q[1] or 1.0) * max(abs(q[1]), 0.3)  # keep the camera off the arm's base
        self.world.reset_joints(q)
        colour, distractors, appearance, mode = self._plan(rng)
        if appearance != self.world.appearance:
            self.world.set_appearance(appearance)
        for bodies in self.pool.values():
            for body, _, _ in bodies:
                self.world.client.resetBasePositionAndOrientation(body, AWAY, [0, 0, 0, 1])
        used = {shape: 0 for shape in SHAPES}
        taken: list[np.ndarray] = []
        if colour is not None:
            target = self._offset(rng, mode)
            self._put(self.config.target_shape, 0, colour, target)
            used[self.config.target_shape] = 1
            taken.append(target)
        else:
            # Nothing in view: the label points nowhere in particular.
            target = np.array([10.0, 10.0])
        for shape, dcolour in distractors:
            spot = self._free_spot(rng, taken)
            if spot is None or used[shape] >= POOL:
                continue
            self._put(shape, used[shape], dcolour, spot)
            used[shape] += 1
            taken.append(spot)
        rgb, _ = self.world.render()
        pixel = project(target, self.k)
        visible = colour is not None and bool(
            -0.5 <= pixel[0] <= self.k.width - 0.5 and -0.5 <= pixel[1] <= self.k.height_px - 0.5
        )
        return rgb, pixel, visible, target


class RenderingCancelled(Exception):
    """`generate`'s progress callback answered False."""


def generate(
    config: DatasetConfig,
    start: int = 0,
    stop: int | None = None,
    progress: Callable[[int, int], bool | None] | None = None,
):
    """(images N×H×W×3 uint8, pixel N×2, visible N, position N×2) of samples [start, stop).
    `progress(done, total)` is called every `PROGRESS_EVERY` images; False stops the rendering
    (RenderingCancelled)."""
    stop = config.n if stop is None else stop
    sampler = SceneSampler(config)
    size = config.image_size
    images = np.empty((stop - start, size, size, 3), np.uint8)
    pixels, visible, positions = (
        np.empty((stop - start, 2)),
        np.empty(stop - start, bool),
        np.empty((stop - start, 2)),
    )
    try:
        for j, i in enumerate(range(start, stop)):
            images[j], pixels[j], visible[j], positions[j] = sampler.render(i)
            if (
                progress is not None
                and (j + 1) % PROGRESS_EVERY == 0
                and progress(j + 1, stop - start) is False
            ):
                raise RenderingCancelled(f"cancelled after {j + 1} images")
    finally:
        sampler.close()
    return images, pixels, visible, positions


def _chunk(args):
    return generate(*args)


def write(
    config: DatasetConfig,
    out: Path,
    workers: int = 1,
    progress: Callable[[int, int], bool | None] | None = None,
) -> dict:
    """Render the set into `out` (images.npy, labels.npz, config.json); answers the summary.
    `progress`: as `generate`'s (one worker only)."""
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    if workers <= 1:
        parts = [generate(config, progress=progress)]
    else:
        import multiprocessing

        bounds = np.linspace(0, config.n, workers + 1).astype(int)
        with multiprocessing.get_context("spawn").Pool(workers) as pool:
            parts = pool.map(
                _chunk, [(config, int(a), int(b)) for a, b in itertools.pairwise(bounds)]
            )
    images, pixels, visible, positions = (np.concatenate([p[i] for p in parts]) for i in range(4))
    seconds = time.perf_counter() - started
    np.save(out / "images.npy", images)
    k = intrinsics_for(config)
    np.savez(
        out / "labels.npz",
        pixel=pixels,
        visible=visible,
        position=positions,
        intrinsics=json.dumps(k.model_dump()),
    )
    summary = {
        **asdict(config),
        "visible": int(visible.sum()),
        "seconds": round(seconds, 2),
        "workers": workers,
    }
    summary["ms_per_image"] = round(1000 * seconds / max(config.n, 1), 3)
    (out / "config.json").write_text(json.dumps(summary, indent=1))
    return summary


def intrinsics_for(config: DatasetConfig):
    """The intrinsics of the set's camera (sim_robot's default, at the set's image size)."""
    s = SimRobotSettings()
    return CameraSpec(
        config.image_size, config.image_size, s.fov_deg, s.camera_height_m
    ).intrinsics()


def load(path: Path, mmap: bool = True):
    """(images, pixel, visible, position, intrinsics dict) of a written set."""
    images = np.load(path / "images.npy", mmap_mode="r" if mmap else None)
    labels = np.load(path / "labels.npz")
    return (
        images,
        labels["pixel"],
        labels["visible"],
        labels["position"],
        json.loads(str(labels["intrinsics"])),
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m services.perception.dataset", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--n", type=int, default=20000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scenario", choices=SCENARIOS, default="mixed")
    parser.add_argument("--target-shape", choices=SHAPES, default="sphere")
    parser.add_argument("--out", type=Path, default=Path("out/perception/train"))
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args(argv)
    config = DatasetConfig(
        n=args.n, seed=args.seed, scenario=args.scenario, target_shape=args.target_shape
    )
    summary = write(config, args.out, args.workers)
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
