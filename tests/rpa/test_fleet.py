"""`rpa/fleet.robot` and `ROBOT_ID` in `rpa/pipeline.robot`: the real `robot` against the gateway's
HTTP contract (the fake gateway of `test_library`: the far side of the keywords' boundary)."""

from __future__ import annotations

import json

import pytest

from tests.conftest import ROOT, free_port
from tests.rpa.fake_gateway import Script, describe, make_app, serve
from tests.rpa.test_library import run_robot

pytestmark = pytest.mark.e2e

ROBOTS = {
    "arm0": describe("arm0", [0.5, 0.4]),
    "arm1": describe("arm1", [0.3, 0.25]),
    "arm2": describe("arm2", [], arm="kuka_iiwa"),
}


def test_fleet_trains_deploys_and_reaches_for_every_planar_robot(tmp_path):
    app, state = make_app(Script(robots=ROBOTS))
    with serve(app, free_port()) as url:
        result = run_robot(
            [
                "--outputdir",
                str(tmp_path),
                "--variable",
                f"BASE_URL:{url}",
                "--variable",
                "EPOCHS:50",
                "--variable",
                "PLACEMENTS:2",
                str(ROOT / "rpa" / "fleet.robot"),
            ],
            ROOT,
        )
    assert result.returncode == 0, result.stdout[-3000:]
    # One training per planar robot, for its own link lengths, on the line scaled to its reach.
    trained = {b["robot_id"]: b for b in state.train_bodies}
    assert set(trained) == {"arm0", "arm1"}
    assert trained["arm1"]["robot"]["link_lengths"] == [0.3, 0.25]
    scale = 0.55 / 0.9
    assert trained["arm1"]["dataset"]["x_max"] == pytest.approx(0.6 * scale)
    assert trained["arm1"]["dataset"]["intercept"] == pytest.approx(0.2 * scale)
    assert trained["arm0"]["dataset"]["x_max"] == pytest.approx(0.6)
    assert state.deployments == {"arm0": "model-job1", "arm1": "model-job2"}
    assert len(state.removed) >= 4 and not state.objects
    output = (tmp_path / "output.xml").read_text()
    assert "robot arm2 is a kuka_iiwa: skipped" in output


def test_pipeline_takes_the_robots_link_lengths_from_its_description(tmp_path):
    app, state = make_app(Script(robots=ROBOTS))
    with serve(app, free_port()) as url:
        result = run_robot(
            [
                "--outputdir",
                str(tmp_path / "rpa"),
                "--variable",
                f"BASE_URL:{url}",
                "--variable",
                "ROBOT_ID:arm1",
                "--variable",
                "PLACEMENTS:2",
                "--variable",
                "EPOCHS:50",
                "--variable",
                "X_MIN:0.1",
                "--variable",
                "X_MAX:0.3",
                "--variable",
                f"DEMO_DIR:{tmp_path / 'demo'}",
                str(ROOT / "rpa" / "pipeline.robot"),
            ],
            ROOT,
        )
    assert result.returncode == 0, result.stdout[-3000:]
    (body,) = state.train_bodies
    assert body["robot_id"] == "arm1" and body["robot"]["link_lengths"] == [0.3, 0.25]
    assert state.deployments == {"arm1": "model-job1"} and state.deployed == "default-model"
    summary = json.loads((tmp_path / "demo" / "summary.json").read_text())
    assert summary["robot_id"] == "arm1" and summary["reached"] == summary["placements"] >= 2


def test_given_link_lengths_win_over_the_description(tmp_path):
    app, state = make_app(Script(robots=ROBOTS))
    with serve(app, free_port()) as url:
        result = run_robot(
            [
                "--outputdir",
                str(tmp_path / "rpa"),
                "--variable",
                f"BASE_URL:{url}",
                "--variable",
                "ROBOT_ID:arm1",
                "--variable",
                "L1:0.31",
                "--variable",
                "L2:0.26",
                "--variable",
                "PLACEMENTS:2",
                "--variable",
                "EPOCHS:50",
                "--variable",
                "X_MIN:0.1",
                "--variable",
                "X_MAX:0.3",
                "--variable",
                f"DEMO_DIR:{tmp_path / 'demo'}",
                "--test",
                "Train A Model From The Assistant's Inputs",
                str(ROOT / "rpa" / "pipeline.robot"),
            ],
            ROOT,
        )
    assert result.returncode == 0, result.stdout[-3000:]
    assert state.train_bodies[0]["robot"]["link_lengths"] == [0.31, 0.26]
