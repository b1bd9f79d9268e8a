"""Every service reads its settings through `services.common.runtime.load_settings`: bad ones end
the process at start with exit code 2 and a line naming the field."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize(
    "service, env, field",
    [
        ("sim_robot", "PINNBOT_SIM_IMAGE_WIDTH", "image_width"),
        ("perception", "PINNBOT_PERCEPTION_MIN_AREA_PX", "min_area_px"),
        ("pinn", "PINNBOT_PINN_TRAIN_THREADS", "train_threads"),
        ("orchestrator", "PINNBOT_ORCHESTRATOR_STALE_DETECTION_S", "stale_detection_s"),
        ("gateway", "PINNBOT_GATEWAY_HTTP_PORT", "http_port"),
    ],
)
def test_every_service_refuses_bad_settings_with_a_clear_message(service, env, field):
    # `services.common.runtime.load_settings`: one line naming the field, exit code 2, no traceback.
    result = subprocess.run(
        [sys.executable, "-m", f"services.{service}"],
        cwd=ROOT,
        env={"PYTHONPATH": str(ROOT), env: "-3x"},
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == 2, result.stderr
    # The line names the env var the user set (the field's own name where it has no alias).
    assert f"{service}: bad settings" in result.stderr and (
        env in result.stderr or field in result.stderr
    )
    assert "Traceback" not in result.stderr
