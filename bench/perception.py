"""Object locators on held-out rendered sets: the colour blob against the CNN.

    python -m bench.perception [--n 500] [--locators out/data/locators] [--json ...] [--md ...]

Sets (`services.perception.dataset` scenarios, seeds and table textures none of training's):
    (a) plain        today's scene: red sphere, plain table, today's light
    (b) light        another light: direction, intensity, ambient
    (c) distractors  2-4 cubes and cylinders in every colour, one in the target's own
    (d) texture      a textured table
    (e) partial      the target's centre within one radius of the border
    (f) absent       no target in view (distractors may be)

Per locator and set: detection rate (the target reported within 4 px of its true pixel, over the
images where it is in view), false positives (something else reported: a wrong place, or a target
where none is, over all images; of the first object a locator answers, and of any object it
answers: the loop goes for the nearest of them), pixel error median/p95 of the detections, metric error after
back-projection to the table (mm), and latency per frame (median, p99; one thread). For the CNN
both runtimes are timed (onnxruntime, torch) and the served one is named.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import cv2
import numpy as np

from bench.common import machine, md_table
from services.common.messages import CameraIntrinsics
from services.perception.camera_model import back_project
from services.perception.cnn_locator import CnnLocator
from services.perception.dataset import DatasetConfig, generate, intrinsics_for
from services.perception.locator import Locator

RESULTS = Path(__file__).resolve().parent / "results"
SETS = {
    "a": "plain",
    "b": "light",
    "c": "distractors",
    "d": "texture",
    "e": "partial",
    "f": "absent",
}
HIT_PX = 4.0
TARGETS = {
    "a": "detection ≥ 99.5 %, median ≤ 0.5 px",
    "b": "detection ≥ 97 %, FP ≤ 1 %",
    "c": "detection ≥ 97 %, FP ≤ 1 %",
    "d": "detection ≥ 97 %, FP ≤ 1 %",
    "e": "detection ≥ 97 %, FP ≤ 1 %",
    "f": "FP ≤ 1 %",
}


def score(locate, images, pixels, visible, positions, k: CameraIntrinsics) -> dict:
    """One locator on one set: rates, errors, latency."""
    found, latency, any_wrong = [], [], 0
    for image, p, seen in zip(images, pixels, visible):
        started = time.perf_counter()
        blobs = locate(image)
        latency.append((time.perf_counter() - started) * 1000.0)
        found.append(blobs[0].pixel if blobs else None)
        any_wrong += any(
            not (seen and np.hypot(b.pixel[0] - p[0], b.pixel[1] - p[1]) <= HIT_PX) for b in blobs
        )
    hits, false, px_err, mm_err = 0, 0, [], []
    for f, p, seen, xy in zip(found, pixels, visible, positions):
        if f is None:
            continue
        error = float(np.hypot(f[0] - p[0], f[1] - p[1]))
        if seen and error <= HIT_PX:
            hits += 1
            px_err.append(error)
            mm_err.append(1000.0 * float(np.linalg.norm(back_project(np.array(f), k) - xy)))
        else:
            false += 1
    n_visible = int(np.sum(visible))
    result = {
        "images": len(images),
        "in_view": n_visible,
        "detection_rate": hits / n_visible if n_visible else None,
        "false_positive_rate": false / len(images),
        "any_false_rate": any_wrong / len(images),
        "latency_ms_median": float(np.median(latency)),
        "latency_ms_p99": float(np.percentile(latency, 99)),
    }
    if px_err:
        result.update(
            px_error_median=float(np.median(px_err)),
            px_error_p95=float(np.percentile(px_err, 95)),
            mm_error_median=float(np.median(mm_err)),
            mm_error_p95=float(np.percentile(mm_err, 95)),
        )
    return result


def run(n: int, seed: int, locators_dir: Path) -> dict:
    cv2.setNumThreads(1)
    load_before = os.getloadavg()
    k = intrinsics_for(DatasetConfig())
    locators = {"blob": Locator().locate}
    cnn = {}
    try:
        for runtime in ("onnxruntime", "torch"):
            cnn[runtime] = CnnLocator(locators_dir, runtime=runtime)
        locators["cnn"] = cnn["onnxruntime"].locate
    except LookupError as exc:
        print(f"no CNN: {exc}")
    results: dict = {"sets": {}, "n_per_set": n, "seed": seed}
    for letter, scenario in SETS.items():
        config = DatasetConfig(
            n=n, seed=seed + ord(letter), scenario=scenario, texture_seeds=(100, 116)
        )
        images, pixels, visible, positions = generate(config)
        results["sets"][letter] = {"scenario": scenario, "target": TARGETS[letter]}
        for name, locate in locators.items():
            results["sets"][letter][name] = score(locate, images, pixels, visible, positions, k)
            print(letter, scenario, name, json.dumps(results["sets"][letter][name]))
    if cnn:
        frame = generate(DatasetConfig(n=1, seed=seed))[0][0]
        results["cnn_runtime"] = {runtime: _latency(loc, frame) for runtime, loc in cnn.items()}
        results["cnn_locator_id"] = cnn["onnxruntime"].locator_id
        results["cnn_threshold"] = cnn["onnxruntime"].threshold
        results["cnn_training"] = {
            "seconds": cnn["onnxruntime"].meta.get("training", {}).get("seconds"),
            "steps": cnn["onnxruntime"].meta.get("training", {}).get("steps"),
        }
    results["machine"] = machine(load_before)
    return results


def _latency(locator: CnnLocator, frame: np.ndarray, repeats: int = 500) -> dict:
    for _ in range(20):
        locator.locate(frame)
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        locator.locate(frame)
        times.append((time.perf_counter() - started) * 1000.0)
    return {"median_ms": float(np.median(times)), "p99_ms": float(np.percentile(times, 99))}


def _machine(m) -> str:
    if isinstance(m, str):  # results written before the load average was recorded
        return m
    before, after = m["load_average_1min"]
    return f"{m['cpus']} cores, {m['platform']}; 1-minute load average before/after: {before} / {after}"


def _pct(value) -> str:
    return "–" if value is None else f"{100 * value:.1f} %"


def _num(value, fmt: str = "{:.2f}") -> str:
    return "–" if value is None else fmt.format(value)


def markdown(results: dict) -> str:
    lines = [
        "# Object locators: colour blob vs CNN (`python -m bench.perception`)",
        "",
        f"{results['n_per_set']} rendered images per set, seed {results['seed']}; {_machine(results['machine'])}.",
        "",
    ]
    rows = []
    for letter, entry in results["sets"].items():
        for name in ("blob", "cnn"):
            if name not in entry:
                continue
            r = entry[name]
            rows.append(
                [f"({letter}) {entry['scenario']}", name, _pct(r["detection_rate"])]
                + [f"{_pct(r['false_positive_rate'])} / {_pct(r.get('any_false_rate'))}"]
                + [f"{_num(r.get('px_error_median'))} / {_num(r.get('px_error_p95'))}"]
                + [f"{_num(r.get('mm_error_median'))} / {_num(r.get('mm_error_p95'))}"]
                + [f"{r['latency_ms_median']:.3f} / {r['latency_ms_p99']:.3f}"]
                + [entry["target"] if name == "cnn" else ""]
            )
    head = ["set", "locator", "detection", "false pos. (first / any object)"]
    head += ["px error median / p95", "mm error median / p95", "latency median / p99 (ms)"]
    head += ["target (CNN)"]
    lines.append(md_table(head, rows))
    if "cnn_runtime" in results:
        lines += ["", "CNN inference on one 128×128 frame, one thread:", ""]
        for runtime, t in results["cnn_runtime"].items():
            lines.append(f"- {runtime}: median {t['median_ms']:.3f} ms, p99 {t['p99_ms']:.3f} ms")
        lines.append(
            f"\nServed: onnxruntime. Locator `{results['cnn_locator_id']}` (presence threshold "
            f"{results['cnn_threshold']:.3f}), training {results['cnn_training']}."
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=500, help="images per set")
    parser.add_argument("--seed", type=int, default=7000)
    parser.add_argument(
        "--locators", type=Path, default=Path("out/data/locators"), help="stored CNN locators"
    )
    parser.add_argument("--json", type=Path, default=RESULTS / "perception.json")
    parser.add_argument("--md", type=Path, default=RESULTS / "perception.md")
    args = parser.parse_args(argv)
    results = run(args.n, args.seed, args.locators)
    args.json.write_text(json.dumps(results, indent=1))
    args.md.write_text(markdown(results))
    print(markdown(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
