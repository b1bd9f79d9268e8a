"""`python -m services.pinn train` then `infer`, as real processes (tiny epochs)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

from services.kinematics.planar2r import Planar2R

ROOT = Path(__file__).resolve().parents[2]


def run(*args: str, data_dir: Path) -> subprocess.CompletedProcess:
    env = {
        **os.environ,
        "PYTHONPATH": str(ROOT),
        "PINNBOT_DATA_DIR": str(data_dir),
        "OMP_NUM_THREADS": "1",
    }
    return subprocess.run(
        [sys.executable, "-m", "services.pinn", *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def test_train_then_infer(tmp_path: Path) -> None:
    data_dir = tmp_path / "data"
    trained = run(
        "train",
        "--link-lengths",
        "0.6",
        "0.4",
        "--dataset",
        "line",
        "--slope",
        "0.4",
        "--intercept",
        "0.25",
        "--epochs",
        "40",
        "--n-collocation",
        "32",
        "--hidden",
        "8",
        "--layers",
        "1",
        "--seed",
        "2",
        "--deploy",
        "arm7",
        data_dir=data_dir,
    )
    assert trained.returncode == 0, trained.stderr
    model_line = next(line for line in trained.stdout.splitlines() if line.startswith("model_id"))
    model_id = model_line.split()[1]
    assert "deployed for arm7" in model_line
    assert "rmse_deg" in trained.stdout and "epoch" in trained.stderr  # metrics; the progress bar
    folder = data_dir / "models" / model_id
    assert {p.name for p in folder.iterdir()} == {
        "model.json",
        "model.safetensors",
        "loss.png",
        "predicted_vs_actual.png",
    }
    meta = json.loads((folder / "model.json").read_text())
    assert (
        meta["arm"]["l1"] == 0.6
        and meta["config"]["dataset"]["slope"] == 0.4
        and meta["config"]["epochs"] == 40
    )

    answered = run(
        "infer",
        "--model",
        "deployed",
        "--robot",
        "arm7",
        "--target",
        "0.5",
        "0.3",
        "--target",
        "3",
        "0",
        data_dir=data_dir,
    )
    assert answered.returncode == 0, answered.stderr
    out = json.loads(answered.stdout)
    assert out["model_id"] == model_id and out["reachable"] == [True, False]
    arm = Planar2R(0.6, 0.4)
    x, y = arm.fk(__import__("numpy").array(out["joint_positions"][0]))
    assert math.hypot(x - 0.5, y - 0.3) <= 1e-6
    assert out["position_error_m"][0] <= 1e-6 and len(out["raw_position_error_m"]) == 2

    relative = run(
        "infer",
        "--model",
        model_id,
        "--relative",
        "0.05",
        "0.0",
        "--joints",
        "0.3",
        "1.0",
        data_dir=data_dir,
    )
    assert relative.returncode == 0, relative.stderr
    world = json.loads(relative.stdout)["world_targets"][0]
    expected = arm.camera_to_world(
        __import__("numpy").array([0.05, 0.0]), __import__("numpy").array([0.3, 1.0])
    )
    assert math.hypot(world[0] - expected[0], world[1] - expected[1]) < 1e-12

    unknown = run(
        "infer",
        "--model",
        "m-20250101T000000000000Z-deadbeef",
        "--target",
        "0.5",
        "0.3",
        data_dir=data_dir,
    )
    assert unknown.returncode != 0 and "unknown model" in unknown.stderr


def test_bad_train_input_names_the_field(tmp_path: Path) -> None:
    bad = run("train", "--epochs", "0", data_dir=tmp_path)
    assert bad.returncode == 2 and "epochs" in bad.stderr
    off = run("train", "--intercept", "5", "--epochs", "1", data_dir=tmp_path)
    assert off.returncode == 2 and "dataset" in off.stderr


def test_main_dispatches_serve_to_the_node_and_the_rest_to_the_cli(monkeypatch) -> None:
    import services.pinn.__main__ as entry
    from services.pinn import cli, node

    calls = []
    monkeypatch.setattr(node, "main", lambda: calls.append("node") or 0)
    monkeypatch.setattr(cli, "main", lambda argv: calls.append(("cli", argv)) or 0)
    assert entry.main([]) == 0 and entry.main(["serve"]) == 0
    assert entry.main(["infer", "--target", "0.1", "0.2"]) == 0
    assert calls == ["node", "node", ("cli", ["infer", "--target", "0.1", "0.2"])]


def test_train_a_spatial_model_from_a_urdf(tmp_path: Path) -> None:
    urdf = ROOT / "tests" / "data" / "arms" / "six_axis_arm.urdf"
    out = tmp_path / "data"
    tiny = (
        "--steps",
        "30",
        "--hidden",
        "32",
        "--layers",
        "2",
        "--heads",
        "2",
        "--no-plots",
        "--out",
        str(out),
    )
    trained = run(
        "train", "--urdf", str(urdf), "--tip", "tool0", *tiny, data_dir=tmp_path / "unused"
    )
    assert trained.returncode == 0, trained.stderr
    model_id = next(
        line for line in trained.stdout.splitlines() if line.startswith("model_id")
    ).split()[1]
    assert "6 joints" in trained.stdout and "-> tool0" in trained.stdout
    meta = json.loads((out / "models" / model_id / "model.json").read_text())
    assert meta["config"]["robot"]["urdf"] == urdf.read_text(encoding="utf-8")
    assert meta["config"]["robot"]["tip_link"] == "tool0"
    assert not (tmp_path / "unused").exists()  # --out, not $PINNBOT_DATA_DIR

    # Two leaves and no tip named: exit 2 naming both, before anything is trained.
    untipped = run("train", "--urdf", str(urdf), *tiny, data_dir=tmp_path / "unused")
    assert untipped.returncode == 2, untipped.stderr
    assert "ee_link" in untipped.stderr and "tool0" in untipped.stderr
