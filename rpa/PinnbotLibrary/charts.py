"""Pure report helpers: the latency table and charts, the reach plot, PNGs for the log."""

from __future__ import annotations

import base64
import io
import math
from html import escape
from typing import Any


def finite_or_none(value: Any) -> Any:
    """JSON has no NaN: a non-finite number becomes null, recursively."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_or_none(v) for v in value]
    return value


def latency_table_html(latency: dict[str, dict[str, float]]) -> str:
    rows = "".join(
        f"<tr><td>{escape(stage)}</td><td>{_fmt(v.get('p50'))}</td><td>{_fmt(v.get('p99'))}</td>"
        f"<td>{int(v.get('count') or 0)}</td></tr>"
        for stage, v in latency.items()
    )
    return (
        "<table border='1' cellpadding='4' style='border-collapse:collapse'>"
        "<tr><th>stage</th><th>p50 (ms)</th><th>p99 (ms)</th><th>samples</th></tr>"
        f"{rows}</table>"
    )


def _fmt(value: Any) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    return f"{float(value):.2f}"


def png_img_html(png: bytes, title: str, width: int = 640) -> str:
    data = base64.b64encode(png).decode("ascii")
    return (
        f"<p><b>{escape(title)}</b></p>"
        f"<img src='data:image/png;base64,{data}' width='{width}' alt='{escape(title)}'>"
    )


def latency_chart_png(latency: dict[str, dict[str, float]]) -> bytes:
    """A bar chart of p50 and p99 per stage (ms, log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    stages = [s for s, v in latency.items() if _positive(v.get("p50")) or _positive(v.get("p99"))]
    fig = Figure(figsize=(8, 4), dpi=100)
    ax = fig.subplots()
    xs = range(len(stages))
    p50 = [latency[s].get("p50") or 0.0 for s in stages]
    p99 = [latency[s].get("p99") or 0.0 for s in stages]
    ax.bar([x - 0.2 for x in xs], p50, width=0.4, label="p50")
    ax.bar([x + 0.2 for x in xs], p99, width=0.4, label="p99")
    ax.set_xticks(list(xs), stages, rotation=30, ha="right")
    ax.set_ylabel("latency (ms)")
    if any(v > 0 for v in p50 + p99):
        ax.set_yscale("log")
    ax.set_title("pinnbot loop latency per stage")
    ax.legend()
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def reach_plot_png(placements: list[dict], line: dict | None) -> bytes:
    """The end effector's path (top view) towards each placed object, with the line if known."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 6), dpi=100)
    ax = fig.subplots()
    if line:
        xs = [line["x_min"], line["x_max"]]
        ax.plot(xs, [line["slope"] * x + line["intercept"] for x in xs], "k--", lw=1, label="line")
    for i, p in enumerate(placements):
        path = p.get("path") or []
        if path:
            ax.plot([q[0] for q in path], [q[1] for q in path], "-", lw=1, alpha=0.8)
        if p.get("position") is None:
            continue
        marker = "o" if p.get("reached") else "x"
        colour = "tab:gray" if p.get("waypoint") else "tab:red"
        ax.plot(
            p["position"][0],
            p["position"][1],
            marker,
            ms=5 if p.get("waypoint") else 8,
            color=colour,
        )
        ax.annotate(
            str(i + 1), p["position"], textcoords="offset points", xytext=(5, 5), fontsize=8
        )
    ax.plot(0, 0, "ks", ms=6, label="base")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("end-effector path to each object\n(o reached, x missed; grey: waypoints)")
    ax.legend(loc="best")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def _positive(value: Any) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value) and value > 0
