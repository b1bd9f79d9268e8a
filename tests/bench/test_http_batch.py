"""bench.http_batch's verdicts: each of issue 29's goals read from the rows of one run, met or
not, and the report that shows them (no stack here: the rows are made up)."""

from __future__ import annotations

from bench.http_batch import BIG, goals, markdown, row


def _rows() -> list[dict]:
    rows = [
        row(f"planar {BIG} in process", BIG, 0.5, None, replicas=2),
        row(f"planar {BIG} HTTP Arrow, 2 pinn", BIG, 0.8, 0.5, replicas=2),  # 1.31 M/s, 0.625 ×
        row("planar 65536 HTTP Arrow, 2 pinn", 65536, 0.055, 0.05, replicas=2),
        row("spatial 10000 in process", 10_000, 0.1, None),
        row("spatial 10000 HTTP Arrow", 10_000, 0.12, 0.1),
    ]
    rows[2]["ratio_to_hand_written"] = 1.2
    single = {"p50_ms": 1.9, "p99_ms": 6.0, "max_ms": 9.0, "count": 1000, "load_1min": 3.0}
    rows.append({"case": "1 planar target, httpx by hand, 2 pinn", "replicas": 2, **single})
    rows.append({"case": "  by hand, pinn's solve (solve_ms), 2 pinn", **single, "p50_ms": 9.0})
    return rows


def test_every_goal_is_judged_from_the_rows_of_the_run() -> None:
    verdicts = {g["goal"]: g["met"] for g in goals(_rows())}
    assert verdicts == {
        f"planar {BIG} HTTP Arrow, 2 pinn: ≥ 1 M targets/s": True,
        f"planar {BIG} HTTP Arrow, 2 pinn: ≥ 0.7 × in-process rate": False,
        "planar 65536 HTTP Arrow, 2 pinn: the client within 10 % of by hand": False,
        "1 planar target, httpx by hand, 2 pinn: p50 ≤ 2 ms": True,
        "spatial 10000 HTTP Arrow: ≤ 1.3 × in-process time": True,
    }


def test_the_report_shows_each_row_and_verdict() -> None:
    rows = _rows()
    result = {
        "machine": {"cpus": 2, "load_average_1min": [2.5, 3.5]},
        "cpu": "x86",
        "chunk_rows": 65536,
        "repeats": 5,
        "gateway_runtime": {"uvloop": True, "httptools": True},
        "rows": rows,
        "goals": goals(rows),
    }
    text = markdown(result)
    assert "2.5 before, 3.5 after" in text and "NOT met" in text
    assert all(r["case"] in text for r in rows)
