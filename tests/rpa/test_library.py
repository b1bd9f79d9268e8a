"""The keyword library against a stand-in gateway (real uvicorn on loopback), and its pure helpers.

The RPA pipeline itself against the real stack is `test_pipeline.py`; here each keyword's
contract is checked in isolation, including the ways it must fail.
"""

from __future__ import annotations

import importlib.util
import itertools
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import ROOT, free_port
from tests.rpa.fake_gateway import Script, make_app, serve

# The package as Robot Framework imports it (`Library    PinnbotLibrary/`): by path, under its own name.
spec = importlib.util.spec_from_file_location(
    "PinnbotLibrary",
    ROOT / "rpa" / "PinnbotLibrary" / "__init__.py",
    submodule_search_locations=[str(ROOT / "rpa" / "PinnbotLibrary")],
)
lib_module = importlib.util.module_from_spec(spec)
sys.modules["PinnbotLibrary"] = lib_module
spec.loader.exec_module(lib_module)
PinnbotLibrary = lib_module.PinnbotLibrary


@pytest.fixture
def gateway(request):
    """(library, fake state) against a fake gateway following the test's `Script`."""
    script = getattr(request, "param", None) or Script()
    app, state = make_app(script)
    with serve(app, free_port()) as url:
        library = PinnbotLibrary(url, api_token=script.token)
        try:
            yield library, state
        finally:
            library.close()


def scripted(**kwargs):
    return pytest.mark.parametrize("gateway", [Script(**kwargs)], indirect=True)


# ---------------------------------------------------------------- pure helpers


def test_positions_along_line_are_equidistant_on_the_line_ends_included():
    points = lib_module.positions_along_line(4, 0.5, 0.2, -0.3, 0.6)
    assert [p[0] for p in points] == pytest.approx([-0.3, 0.0, 0.3, 0.6])
    assert all(p[1] == pytest.approx(0.5 * p[0] + 0.2) for p in points)
    inner = lib_module.positions_along_line(2, 0.5, 0.2, -0.3, 0.6, margin=0.1)
    assert [p[0] for p in inner] == pytest.approx([-0.2, 0.5])
    assert lib_module.positions_along_line(1, 0.0, 0.3, 0.0, 0.4) == [[0.2, 0.3]]


@pytest.mark.parametrize("bad", [0, -2])
def test_positions_along_line_refuses_no_positions(bad):
    with pytest.raises(ValueError, match="count"):
        lib_module.positions_along_line(bad, 0.5, 0.2, -0.3, 0.6)


@pytest.mark.parametrize(
    "text, point", [("0.3, 0.35", [0.3, 0.35]), ("[0.1,-0.2]", [0.1, -0.2]), ((1, 2), [1.0, 2.0])]
)
def test_parse_point_accepts_lists_and_text(text, point):
    assert lib_module.parse_point(text) == point


@pytest.mark.parametrize("bad", ["0.3", "a, b", [1.0, float("nan")], [1, 2, 3], 5])
def test_parse_point_names_the_field(bad):
    with pytest.raises(ValueError, match="position"):
        lib_module.parse_point(bad)


def test_route_starts_at_the_nearer_end_and_keeps_steps_short():
    line = lib_module.positions_along_line(3, 0.5, 0.2, -0.3, 0.6)  # 0.503 m apart
    route = lib_module.route_from([0.7, 0.35], line, max_step=0.12)
    stops = [p for p, waypoint in route if not waypoint]
    assert stops == list(reversed(line))
    points = [[0.7, 0.35]] + [p for p, _ in route]
    steps = [lib_module.distance(a, b) for a, b in itertools.pairwise(points)]
    assert max(steps) <= 0.12 + 1e-9
    assert sum(1 for _, waypoint in route if waypoint) == len(route) - 3
    # Already close: no waypoints at all.
    assert lib_module.route_from([0.0, 0.2], [[0.05, 0.2], [0.1, 0.2]], 0.12) == [
        ([0.05, 0.2], False),
        ([0.1, 0.2], False),
    ]
    with pytest.raises(ValueError, match="max_step"):
        lib_module.route_from([0, 0], line, 0)


def test_summary_json_has_no_nan():
    assert lib_module.finite_or_none({"a": [1.0, math.nan], "b": {"c": math.inf}}) == {
        "a": [1.0, None],
        "b": {"c": None},
    }


def test_latency_chart_is_a_png():
    png = lib_module.latency_chart_png(
        {"ik": {"p50": 1.0, "p99": 2.0}, "end_to_end": {"p50": 9.0, "p99": math.nan}}
    )
    assert png.startswith(b"\x89PNG")


# ---------------------------------------------------------------- against the stand-in gateway


@pytest.mark.e2e
@scripted(not_ready_for=3)
def test_wait_until_gateway_is_ready_waits_through_503(gateway):
    library, state = gateway
    assert library.wait_until_gateway_is_ready(timeout=5) == {"ready": True}
    assert state.ready_calls == 4


@pytest.mark.e2e
@scripted(not_ready_for=10_000)
def test_wait_until_gateway_is_ready_times_out_with_what_is_missing(gateway):
    library, _ = gateway
    with pytest.raises(AssertionError, match=r"not ready after .*503.*missing"):
        library.wait_until_gateway_is_ready(timeout=0.6)


@pytest.mark.e2e
def test_wait_until_gateway_is_ready_fails_when_nothing_listens():
    library = PinnbotLibrary(f"http://127.0.0.1:{free_port()}")
    with pytest.raises(AssertionError, match="ConnectError"):
        library.wait_until_gateway_is_ready(timeout=0.3)


@pytest.mark.e2e
def test_start_training_sends_the_assistants_inputs(gateway):
    library, state = gateway
    job_id = library.start_training(
        l1=0.6,
        l2=0.3,
        slope=-1.0,
        intercept=0.1,
        x_min=-0.2,
        x_max=0.5,
        epochs=123,
        physics_weight=0.4,
        seed=7,
    )
    assert job_id == "job1"
    body = state.train_bodies[0]
    assert body["robot"] == {"kind": "planar2r", "link_lengths": [0.6, 0.3]}
    assert body["dataset"] == {
        "kind": "line",
        "slope": -1.0,
        "intercept": 0.1,
        "x_min": -0.2,
        "x_max": 0.5,
        "n_train": 30,
        "n_eval": 100,
    }
    assert (body["epochs"], body["physics_weight"], body["seed"], body["deploy"]) == (
        123,
        0.4,
        7,
        False,
    )
    assert "learning_rate" not in body


@pytest.mark.e2e
def test_start_training_refuses_an_unknown_dataset(gateway):
    library, state = gateway
    with pytest.raises(ValueError, match="dataset"):
        library.start_training(dataset="circle")
    assert state.train_bodies == []


@pytest.mark.e2e
@pytest.mark.parametrize(
    "gateway", [Script(events=True), Script(events=False)], indirect=True, ids=["sse", "polling"]
)
def test_wait_until_training_finishes_returns_the_final_job(gateway):
    library, _ = gateway
    library.start_training(epochs=50)
    job = library.wait_until_training_finishes(timeout=10)
    assert job["status"] == "succeeded"
    assert job["model_id"] == "model-job1"
    assert library.metric_should_be_at_least("accuracy_pct", 96.2) == 99.0
    assert library.metric_should_be_at_most("rmse_deg", 0.85) == 0.2


@pytest.mark.e2e
@scripted(job_outcome="failed")
def test_wait_until_training_finishes_fails_with_the_jobs_error(gateway):
    library, _ = gateway
    library.start_training(epochs=50)
    with pytest.raises(AssertionError, match="failed: diverged"):
        library.wait_until_training_finishes(timeout=10)
    with pytest.raises(AssertionError, match="no model was trained"):
        library.deploy_model()


@pytest.mark.e2e
@scripted(job_steps=10_000, events=False)
def test_wait_until_training_finishes_times_out(gateway):
    library, _ = gateway
    library.start_training(epochs=50)
    with pytest.raises(AssertionError, match="still running after"):
        library.wait_until_training_finishes(timeout=0.5)


@pytest.mark.e2e
@scripted(metrics={"accuracy_pct": 90.0, "rmse_deg": 2.5})
def test_metric_thresholds_fail_with_the_value(gateway):
    library, _ = gateway
    library.start_training(epochs=50)
    library.wait_until_training_finishes(timeout=10)
    with pytest.raises(AssertionError, match="accuracy_pct = 90 should be at least 96.2"):
        library.metric_should_be_at_least("accuracy_pct", 96.2)
    with pytest.raises(AssertionError, match="rmse_deg = 2.5 should be at most 0.85"):
        library.metric_should_be_at_most("rmse_deg", 0.85)
    with pytest.raises(AssertionError, match="no metric 'f1'"):
        library.metric_should_be_at_least("f1", 0.5)


@pytest.mark.e2e
def test_log_training_plots_fetches_pngs_and_saves_them(gateway, tmp_path):
    library, _ = gateway
    library.start_training(epochs=50)
    library.wait_until_training_finishes(timeout=10)
    urls = library.log_training_plots(save_dir=str(tmp_path))
    assert urls == [
        "/models/model-job1/plots/loss.png",
        "/models/model-job1/plots/predicted_vs_actual.png",
    ]
    saved = sorted(p.name for p in tmp_path.iterdir())
    assert saved == ["model-job1_loss.png", "model-job1_predicted_vs_actual.png"]
    assert all((tmp_path / name).read_bytes().startswith(b"\x89PNG") for name in saved)


@pytest.mark.e2e
def test_deploy_model_then_deployed_model_should_be(gateway):
    library, state = gateway
    library.start_training(epochs=50)
    library.wait_until_training_finishes(timeout=10)
    with pytest.raises(AssertionError, match="should be model-job1, is default-model"):
        library.deployed_model_should_be()
    library.deploy_model()
    assert state.deployed == "model-job1"
    library.deployed_model_should_be()


@pytest.mark.e2e
def test_arm_reaches_a_placed_object_and_it_is_removed(gateway):
    library, state = gateway
    object_id = library.place_object("0.3, 0.35")
    error = library.wait_until_arm_reaches_object(object_id, tolerance=0.002, timeout=5)
    assert error <= 0.002
    library.remove_object(object_id)
    assert state.removed == [object_id] and state.objects == {}
    assert library.all_placed_objects_should_be_reached(1) == 1
    with pytest.raises(AssertionError, match=r"at least 2\): placed 1"):
        library.all_placed_objects_should_be_reached(2)


@pytest.mark.e2e
@scripted(approach=0.0)
def test_an_object_not_reached_fails_and_is_recorded(gateway, tmp_path):
    library, _ = gateway
    object_id = library.place_object([0.3, 0.35])
    with pytest.raises(AssertionError, match=r"did not reach object obj1 .* within 2.00 mm"):
        library.wait_until_arm_reaches_object(object_id, tolerance=0.002, timeout=0.3)
    with pytest.raises(AssertionError, match=r"placed 1, reached 0, missed \['obj1'\]"):
        library.all_placed_objects_should_be_reached(1)
    summary = library.write_summary(str(tmp_path / "summary.json"))
    assert (summary["placements"], summary["reached"]) == (1, 0)
    assert summary["final_errors_m"][0] == pytest.approx(math.hypot(0.9 - 0.3, 0.35), abs=1e-6)


@pytest.mark.e2e
def test_hold_requires_the_end_effector_to_stay_within_tolerance(gateway):
    library, _ = gateway
    object_id = library.place_object([0.3, 0.35])
    library.wait_until_arm_reaches_object(object_id, tolerance=0.002, timeout=5, hold=0.3)
    record = library._run.placements[-1]
    assert record["reached"] and record["seconds"] >= 0.3


@pytest.mark.e2e
def test_write_summary_has_the_contracted_keys(gateway, tmp_path):
    library, _ = gateway
    library.start_training(epochs=50)
    library.wait_until_training_finishes(timeout=10)
    for position in library.route_from_end_effector(
        lib_module.positions_along_line(2, 0.5, 0.2, 0.4, 0.6)
    ):
        object_id = library.place_object(position)
        library.wait_until_arm_reaches_object(object_id, timeout=5)
        library.remove_object(object_id)
    library.log_latency_table(save_dir=str(tmp_path))
    library.latency_should_include_stage("end_to_end")
    with pytest.raises(AssertionError, match="should include stage 'render'"):
        library.latency_should_include_stage("render")
    library.write_summary(str(tmp_path / "summary.json"))
    summary = json.loads((tmp_path / "summary.json").read_text())
    # The end effector starts at (0.9, 0): 0.58 m to the line's nearer end (0.6, 0.5) take four
    # waypoints, the 0.22 m on to (0.4, 0.4) one.
    assert (summary["placements"], summary["reached"]) == (7, 7)
    assert (summary["line_placements"], summary["line_reached"]) == (2, 2)
    assert [o["waypoint"] for o in summary["objects"]] == [True] * 4 + [False, True, False]
    assert all(e <= 0.002 for e in summary["final_errors_m"])
    assert summary["latency_ms"]["end_to_end"] == {"p50": 9.5, "p99": 20.0, "count": 100}
    assert summary["model_id"] == "model-job1" and summary["metrics"]["accuracy_pct"] == 99.0
    assert (tmp_path / "latency.png").read_bytes().startswith(b"\x89PNG")
    assert (tmp_path / "reach.png").read_bytes().startswith(b"\x89PNG")


@pytest.mark.e2e
@scripted(token="s3cret")
def test_the_token_goes_with_mutating_requests(gateway):
    library, state = gateway
    library.place_object([0.3, 0.35])
    assert state.auth_seen == ["Bearer s3cret"]
    anonymous = PinnbotLibrary(library._gateway.base_url)
    with pytest.raises(AssertionError, match="401"):
        anonymous.place_object([0.3, 0.35])


# ---------------------------------------------------------------- the pipeline file itself


def run_robot(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "robot", "--rpa", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


@pytest.mark.e2e
def test_pipeline_dry_run_parses_with_the_inputs_file(tmp_path):
    result = run_robot(
        [
            "--dryrun",
            "--outputdir",
            str(tmp_path),
            "--variablefile",
            str(ROOT / "rpa" / "inputs" / "paper.yaml"),
            str(ROOT / "rpa" / "pipeline.robot"),
        ],
        ROOT,
    )
    assert result.returncode == 0, result.stdout[-3000:]


@pytest.mark.e2e
def test_pipeline_runs_against_the_gateway_contract(tmp_path):
    app, state = make_app(Script(not_ready_for=2))
    with serve(app, free_port()) as url:
        result = run_robot(
            [
                "--outputdir",
                str(tmp_path / "rpa"),
                "--variable",
                f"BASE_URL:{url}",
                "--variable",
                "PLACEMENTS:3",
                "--variable",
                "EPOCHS:100",
                "--variable",
                "X_MIN:0.4",
                "--variable",
                "LEARNING_RATE:0.002",
                "--variable",
                f"DEMO_DIR:{tmp_path / 'demo'}",
                str(ROOT / "rpa" / "pipeline.robot"),
            ],
            ROOT,
        )
    assert result.returncode == 0, result.stdout[-3000:]
    summary = json.loads((tmp_path / "demo" / "summary.json").read_text())
    assert summary["placements"] == summary["reached"] >= 3
    assert summary["line_placements"] == summary["line_reached"] == 3
    assert set(summary["latency_ms"]["end_to_end"]) >= {"p50", "p99"}
    body = state.train_bodies[0]
    assert (
        body["epochs"],
        body["learning_rate"],
        body["dataset"]["kind"],
        body["dataset"]["x_min"],
    ) == (100, 0.002, "line", 0.4)
    assert state.deployed == "model-job1"
    assert len(state.removed) == summary["placements"]
    # The two training plots, the latency chart and the reach plot, embedded in the log.
    output = (tmp_path / "rpa" / "output.xml").read_text()
    assert output.count("data:image/png;base64,") == 4
    assert "HTTP Request:" not in output  # httpx's per-request lines stay out of the log


@pytest.mark.e2e
@scripted(state_unavailable_for=3)
def test_waiting_for_the_arm_rides_out_a_gateway_that_is_briefly_unavailable(gateway):
    library, state = gateway
    object_id = library.place_object([0.3, 0.35])
    assert library.wait_until_arm_reaches_object(object_id, timeout=5) <= 0.002
    assert state.state_reads > 3


@pytest.mark.e2e
@scripted(state_unavailable_for=10_000)
def test_waiting_for_the_arm_fails_with_the_gateways_answer_when_it_stays_unavailable(gateway):
    library, _ = gateway
    object_id = library.place_object([0.3, 0.35])
    with pytest.raises(AssertionError, match="no state after .*503.*sim_robot unreachable"):
        library.wait_until_arm_reaches_object(object_id, timeout=0.3)
    assert library._run.placements[-1]["reached"] is False


def test_the_components_share_one_context_and_two_libraries_share_nothing():
    one, two = PinnbotLibrary("http://127.0.0.1:1"), PinnbotLibrary("http://127.0.0.1:2")
    try:
        components = one.keywords  # robotlibcore: keyword name → the bound method of its component
        owners = {method.__self__ for method in components.values()}
        assert len(owners) == len(lib_module.COMPONENTS)
        assert {id(c.ctx) for c in owners} == {id(one._ctx)}
        assert all(c._run is one._run and c._gateway is one._gateway for c in owners)
        one.keywords["Place Object"].__self__._run.objects["o1"] = [0.1, 0.2]
        assert two._run.objects == {} and two._gateway.base_url == "http://127.0.0.1:2"
        for cls in lib_module.COMPONENTS:
            assert not {"_run", "_gateway", "ctx"} & set(vars(cls)), cls  # nothing on the class
    finally:
        one.close()
        two.close()
