"""Keywords: the loop's latency, and the run's summary."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

from robot.api import logger
from robot.api.deco import keyword

from .charts import (
    finite_or_none,
    latency_chart_png,
    latency_table_html,
    png_img_html,
    reach_plot_png,
)
from .client import GatewayError
from .context import Component


class ReportKeywords(Component):
    @keyword("Get Latency")
    def get_latency(self, robot_id: str = "arm0") -> dict:
        """`GET /robots/{robot_id}/latency`: ``{stage: {p50, p99, count}}`` in ms.

        The gateway answers ``{"robot_id": ..., "stages": {stage: ...}}``; this returns the stages.
        """
        with self._gateway.errors():
            latency = self._api.latency(robot_id).stages
        self._run.latency = latency
        return latency

    @keyword("Log Latency Table")
    def log_latency_table(self, robot_id: str = "arm0", save_dir: str | None = None) -> dict:
        """Puts the loop's per-stage latency (p50, p99 in ms) into the log as a table and a chart.

        With ``save_dir`` the chart is also written there as ``latency.png``. Returns the
        latency.
        """
        latency = self.get_latency(robot_id)
        logger.info(latency_table_html(latency), html=True)
        if latency:
            png = latency_chart_png(latency)
            logger.info(png_img_html(png, "latency per stage"), html=True)
            if save_dir:
                path = Path(save_dir) / "latency.png"
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_bytes(png)
                self._run.plots.append(str(path))
        return latency

    @keyword("Latency Should Include Stage")
    def latency_should_include_stage(self, stage: str, latency: dict | None = None) -> None:
        """Fails unless ``stage`` has samples and finite p50 and p99 (``latency`` defaults to the last read)."""
        latency = latency if latency is not None else (self._run.latency or self.get_latency())
        entry = latency.get(stage)
        if not entry:
            raise AssertionError(
                f"latency should include stage {stage!r}; it has {sorted(latency)}"
            )
        for q in ("p50", "p99"):
            value = entry.get(q)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise AssertionError(f"latency of {stage} should have a finite {q}, has {value!r}")

    @keyword("Write Summary")
    def write_summary(self, path: str = "out/demo/summary.json", robot_id: str = "arm0") -> dict:
        """Writes this run's summary as JSON to ``path`` and returns it.

        Keys: ``placements`` and ``reached`` (counts), ``objects`` (each placement: position,
        reached, final error, seconds), ``final_errors_m``, ``max_final_error_m``,
        ``latency_ms`` (``{stage: {p50, p99, count}}``, ``end_to_end`` among them), the job,
        model and metrics. The latency is read again if the gateway answers; the end-effector
        paths go into ``reach.png`` beside the summary. Meant for the suite teardown, so it also
        runs when a task failed.
        """
        out = Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        try:
            self.get_latency(robot_id)
        except (GatewayError, ValueError) as exc:
            logger.warn(f"latency not read for the summary: {exc}")
        job = self._run.job or {}
        placements = self._run.placements
        finals = [p["final_error_m"] for p in placements]
        known = [e for e in finals if e is not None]
        training = self._run.training or {}
        line = (
            training.get("dataset")
            if (training.get("dataset") or {}).get("kind") == "line"
            else None
        )
        if placements:
            try:
                png = reach_plot_png(placements, line)
                (out.parent / "reach.png").write_bytes(png)
                self._run.plots.append(str(out.parent / "reach.png"))
                logger.info(png_img_html(png, "end-effector paths"), html=True)
            except Exception as exc:  # noqa: BLE001 - a plot must not lose the summary
                logger.warn(f"reach plot failed: {exc}")
        if self._run.latency:
            # Redrawn from the latency just read, so that the chart and summary.json agree.
            latency_png = out.parent / "latency.png"
            try:
                latency_png.write_bytes(latency_chart_png(self._run.latency))
                self._run.plots.append(str(latency_png))
            except Exception as exc:  # noqa: BLE001 - a chart must not lose the summary
                logger.warn(f"latency chart failed: {exc}")
        summary = {
            "base_url": self._gateway.base_url,
            "robot_id": robot_id,
            "placements": len(placements),
            "reached": sum(1 for p in placements if p["reached"]),
            "line_placements": sum(1 for p in placements if not p.get("waypoint")),
            "line_reached": sum(1 for p in placements if p["reached"] and not p.get("waypoint")),
            "final_errors_m": finals,
            "max_final_error_m": max(known) if known else None,
            "objects": [{k: v for k, v in p.items() if k != "path"} for p in placements],
            "latency_ms": {
                stage: {"p50": v.get("p50"), "p99": v.get("p99"), "count": v.get("count")}
                for stage, v in (self._run.latency or {}).items()
            },
            "job_id": job.get("job_id"),
            "job_status": job.get("status"),
            "model_id": job.get("model_id"),
            "deployed_model": self._run.deployed_model,
            "metrics": job.get("metrics") or {},
            "training": training,
            "training_seconds": self._run.training_seconds,
            "held_out": self._run.held_out,
            "plots": list(dict.fromkeys(self._run.plots)),
            "elapsed_s": time.time() - self._run.started,
        }
        summary = finite_or_none(summary)
        out.write_text(json.dumps(summary, indent=2) + "\n")
        logger.info(f"summary written to {out}:\n{json.dumps(summary, indent=2)}")
        return summary
