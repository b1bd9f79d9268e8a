"""`make demo`'s pure parts: the robot command it runs, the ports it takes, the summary it prints."""

from __future__ import annotations

import socket
import sys
from pathlib import Path

from services.stack import demo


def test_robot_command_runs_the_pipeline_of_this_python_against_the_stack():
    cmd = demo.robot_command(
        "http://127.0.0.1:9999", Path("/o/rpa"), Path("/o/demo"), ["EPOCHS:5"], api_token="t"
    )
    assert cmd[:5] == [sys.executable, "-m", "robot", "--rpa", "--outputdir"] and cmd[5] == "/o/rpa"
    pairs = {cmd[i + 1] for i, arg in enumerate(cmd) if arg == "--variable"}
    assert pairs == {
        "BASE_URL:http://127.0.0.1:9999",
        "DEMO_DIR:/o/demo",
        "API_TOKEN:t",
        "EPOCHS:5",
    }
    assert cmd[-1] == str(demo.PIPELINE) and demo.PIPELINE.exists()


def test_a_taken_port_is_replaced_by_a_free_one():
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        other = demo.port_or_free(port)
        assert other != port
    with socket.socket() as s:
        s.bind(("127.0.0.1", other))  # it was free


def test_the_printed_summary_names_reached_objects_errors_and_latency():
    text = demo.format_summary(
        {
            "model_id": "m1",
            "training_seconds": 12.3,
            "metrics": {"accuracy_pct": 99.5, "rmse_deg": 0.123},
            "placements": 5,
            "reached": 4,
            "line_placements": 3,
            "line_reached": 3,
            "final_errors_m": [0.0005, 0.0015, None],
            "latency_ms": {
                "ik": {"p50": 1.25, "p99": 4.5},
                "end_to_end": {"p50": 3.5, "p99": None},
            },
        }
    )
    assert "m1 in 12 s: accuracy 99.5 %, RMSE 0.123°" in text
    assert "4 of 5 reached (3 of 3 on the line" in text
    assert "max 1.50 mm, mean 1.00 mm" in text
    assert any(line.split()[:3] == ["end_to_end", "3.50", "–"] for line in text.splitlines())
