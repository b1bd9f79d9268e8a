"""The RPA acceptance run: the real `robot` on `rpa/pipeline.robot` against the real embedded stack.

It goes through `make demo`'s own entry point (`services.stack.demo.main`) with every
output under a temporary folder: an `EmbeddedStack` on free ports with a fresh data dir, then the
pipeline as a `python -m robot` subprocess with small epochs and a few placements on a short
stretch of the paper's line. Checked: the exit code (every task passed), the summary the
pipeline wrote (every placed object reached within the tolerance, the latency of every stage
including `end_to_end`, the trained model deployed and meeting the paper's thresholds), the plots,
and what the demo prints.
"""

from __future__ import annotations

import json

import pytest

from services.stack import demo
from tests.conftest import free_port

PLACEMENTS = 3
TOLERANCE_M = 0.002
EPOCHS = 300


@pytest.mark.e2e
@pytest.mark.timeout(180)
def test_the_pipeline_trains_deploys_and_reaches_every_object(tmp_path, capfd):
    variables = [
        f"EPOCHS:{EPOCHS}",
        f"PLACEMENTS:{PLACEMENTS}",
        # A short stretch of the line, in its untrained 40 %, so that the route needs few waypoints.
        "X_MIN:0.3",
        "X_MAX:0.5",
        f"TOLERANCE:{TOLERANCE_M}",
        "REACH_TIMEOUT:20 s",
        "READY_TIMEOUT:60 s",
        "TRAIN_TIMEOUT:90 s",
    ]
    http_port = free_port()
    args = [
        "--out",
        str(tmp_path),
        "--router-port",
        str(free_port()),
        "--http-port",
        str(http_port),
        "--ready-timeout",
        "90",
    ]
    for variable in variables:
        args += ["--variable", variable]
    rc = demo.main(args)
    captured = capfd.readouterr()
    printed = captured.out
    logs = "\n".join(
        f"----- {p.name}\n{p.read_text(errors='replace')[-2000:]}"
        for p in (tmp_path / "demo" / "logs").glob("*.log")
    )
    assert rc == 0, f"{printed[-4000:]}\n{captured.err[-3000:]}\n{logs}"

    demo_dir, rpa_dir = tmp_path / "demo", tmp_path / "rpa"
    summary = json.loads((demo_dir / "summary.json").read_text())
    assert summary["line_placements"] == summary["line_reached"] == PLACEMENTS
    assert summary["placements"] == summary["reached"] >= PLACEMENTS
    assert len(summary["final_errors_m"]) == summary["placements"]
    assert all(0 <= e <= TOLERANCE_M for e in summary["final_errors_m"])
    assert summary["max_final_error_m"] <= TOLERANCE_M
    for stage in ("end_to_end", "ik", "detection"):
        entry = summary["latency_ms"][stage]
        assert 0 < entry["p50"] <= entry["p99"], (stage, entry)
        assert entry["count"] > 0
    assert summary["job_status"] == "succeeded"
    assert summary["deployed_model"] == summary["model_id"]
    assert summary["metrics"]["accuracy_pct"] >= 96.2 and summary["metrics"]["rmse_deg"] <= 0.85
    assert (
        summary["training"]["dataset"]["kind"] == "line" and summary["training"]["epochs"] == EPOCHS
    )
    for name in ("latency.png", "reach.png", f"{summary['model_id']}_loss.png"):
        assert (demo_dir / name).read_bytes().startswith(b"\x89PNG"), name
    assert (rpa_dir / "log.html").exists() and (rpa_dir / "report.html").exists()

    assert f"objects    {summary['reached']} of {summary['placements']} reached" in printed
    assert "end_to_end" in printed and str(rpa_dir / "report.html") in printed
    assert "\nPASS in " in printed
    assert f"web console http://127.0.0.1:{http_port}/" in printed
