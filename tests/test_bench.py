"""Regression gate: the test-profile benchmark against committed accuracy thresholds.

Runs ``globallocal bench --profile test --seeds 1`` on all four workpieces (the
whole pipeline on freshly simulated captures, compared with the virtual rig's
truth) and checks bench.json against bench/thresholds.json. Timings are not
gated: they belong to the benchmark, not to a pass/fail test.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from globallocal.bench import BENCH_WORKPIECES, _get
from globallocal.cli import app

THRESHOLDS = json.loads((Path(__file__).resolve().parents[1] / "bench" / "thresholds.json").read_text())


@pytest.fixture(scope="module")
def bench_result(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    res = CliRunner().invoke(app, ["bench", "--profile", "test", "--seeds", "1", "--out", str(out)])
    assert res.exit_code == 0, res.output
    return json.loads((out / "bench.json").read_text()), out


def test_bench_writes_tables_and_plots(bench_result):
    result, out = bench_result
    md = (out / "bench.md").read_text()
    for wp in BENCH_WORKPIECES:
        assert f"| {wp} |" in md
    assert "paper Table 1" in md and "4703" in md
    for png in ("error_along_seam.png", "stage_times.png"):
        assert (out / png).stat().st_size > 5000
    assert result["machine"]["cpu_count"] >= 1
    assert all(r.get("report") for r in result["runs"]), [r.get("error") for r in result["runs"]]


@pytest.mark.parametrize("workpiece", BENCH_WORKPIECES)
def test_accuracy_within_thresholds(bench_result, workpiece):
    result, _ = bench_result
    runs = [r["report"] for r in result["runs"] if r["workpiece"] == workpiece]
    assert runs, f"no run for {workpiece}"
    limits = {**THRESHOLDS["all"], **THRESHOLDS.get(workpiece, {})}
    failures = []
    for key, lim in limits.items():
        for rep in runs:
            v = _get(rep, key)
            assert v is not None, f"{workpiece}: {key} missing from the report"
            arr = np.atleast_1d(np.asarray(v, dtype=float))
            if "max" in lim and np.any(arr > lim["max"]):
                failures.append(f"{key} = {arr.round(4).tolist()} > {lim['max']}")
            if "min" in lim and np.any(arr < lim["min"]):
                failures.append(f"{key} = {arr.round(4).tolist()} < {lim['min']}")
    assert not failures, f"{workpiece}: " + "; ".join(failures)
