"""Benchmark report: summary numbers, tables and figures from real (synthetic) MCAP logs."""

from __future__ import annotations

import csv
import logging
import math
import runpy
from pathlib import Path

import numpy as np
import pytest

from nscdf.bench.log import RunLogWriter
from nscdf.report.benchmark import (
    PAPER_STATIC_RESULTS,
    load_runs,
    run_report,
    summarise,
    write_tables,
)

pytestmark = pytest.mark.timeout(120)

SYSTEMS = {"sc3": 3, "mr": 4}
PLANNERS = ("pbrm_star", "prm_star_fcl")
META = {"git_revision": "test", "params_hash": "0"}
PNG = b"\x89PNG\r\n\x1a\n"


def _spec() -> list[dict]:
    """The queries to write, as plain numbers (the expected values derive from these)."""
    out = []
    for si, system in enumerate(SYSTEMS):
        for pi, planner in enumerate(PLANNERS):
            for w in range(2):
                for q in range(3):
                    success = not (system == "sc3" and planner == "prm_star_fcl" and (w, q) == (1, 2))
                    fcl = True
                    if system == "sc3" and planner == "pbrm_star" and (w, q) == (0, 1):
                        fcl = False
                    if system == "mr" and planner == "pbrm_star" and (w, q) == (0, 0):
                        fcl = None  # not checked: excluded from the rejection rate
                    base = 3.0 if planner == "pbrm_star" else 1000.0
                    out.append({
                        "system": system, "planner": planner, "world_id": w, "query_id": q,
                        "success": success,
                        "time_ms": base * (1 + 0.1 * (3 * w + q)) + si,
                        "length": (1.5 + 0.1 * q + 0.05 * w + 0.2 * (1 - pi) + 0.3 * si)
                        if success else None,
                        "fcl": fcl if success else None,
                    })
    return out


def _write(root: Path, spec: list[dict], setting: str = "paper") -> None:
    for system, dim in SYSTEMS.items():
        for planner in PLANNERS:
            path = root / system / "runs" / setting / f"{planner}.mcap"
            with RunLogWriter(path, META) as log:
                for w in range(2):
                    log.write_world({"world_id": w, "system": system,
                                     "obstacles": [{"family": "sphere", "g": [0.1, 0, 0, 0.1]}]})
                for r in spec:
                    if (r["system"], r["planner"]) != (system, planner):
                        continue
                    start, goal = np.zeros(dim), np.full(dim, 0.5)
                    log.write_query({
                        "world_id": r["world_id"], "query_id": r["query_id"], "system": system,
                        "planner": planner, "start": start, "goal": goal,
                        "success": r["success"],
                        "path": np.vstack([start, goal]) if r["success"] else np.zeros((0, dim)),
                        "length": r["length"], "time_ms": r["time_ms"],
                        "phases_ms": {"query": r["time_ms"]},
                        "fcl_collision_free": r["fcl"], "n_collision_checks": 10,
                        "corridor": None,
                    })


def _median(xs):
    xs = sorted(xs)
    n = len(xs)
    return xs[n // 2] if n % 2 else 0.5 * (xs[n // 2 - 1] + xs[n // 2])


def _p95(xs):
    xs = sorted(xs)
    h = (len(xs) - 1) * 0.95
    lo = math.floor(h)
    return xs[lo] + (h - lo) * (xs[min(lo + 1, len(xs) - 1)] - xs[lo])


@pytest.fixture
def results(tmp_path) -> tuple[Path, list[dict]]:
    spec = _spec()
    _write(tmp_path / "results", spec)
    return tmp_path / "results", spec


def test_load_runs_adds_setting(results):
    root, spec = results
    df = load_runs(root)
    assert len(df) == len(spec)
    assert set(df["setting"]) == {"paper"}
    assert set(df["system"]) == set(SYSTEMS) and set(df["planner"]) == set(PLANNERS)


def test_summarise_matches_independent_computation(results):
    root, spec = results
    summary = summarise(load_runs(root)).set_index(["system", "setting", "planner"])
    assert len(summary) == len(SYSTEMS) * len(PLANNERS)
    for system in SYSTEMS:
        solved = {}
        for r in spec:
            if r["system"] == system and r["success"]:
                solved.setdefault((r["world_id"], r["query_id"]), set()).add(r["planner"])
        common = {k for k, v in solved.items() if v == set(PLANNERS)}
        medians = {}
        for planner in PLANNERS:
            rs = [r for r in spec if (r["system"], r["planner"]) == (system, planner)]
            ok = [r for r in rs if r["success"]]
            checked = [r for r in ok if r["fcl"] is not None]
            t = [r["time_ms"] for r in ok]
            medians[planner] = _median(t)
            row = summary.loc[(system, "paper", planner)]
            assert row["n"] == len(rs) == 6
            assert row["n_success"] == len(ok)
            assert row["success_rate"] == pytest.approx(len(ok) / len(rs))
            assert row["time_ms_median"] == pytest.approx(_median(t))
            assert row["time_ms_p95"] == pytest.approx(_p95(t))
            assert row["time_ms_mean"] == pytest.approx(sum(t) / len(t))
            assert row["length_mean"] == pytest.approx(sum(r["length"] for r in ok) / len(ok))
            cl = [r["length"] for r in ok if (r["world_id"], r["query_id"]) in common]
            assert row["n_common"] == len(cl) == len(common)
            assert row["length_common_mean"] == pytest.approx(sum(cl) / len(cl))
            n_rej = sum(r["fcl"] is False for r in checked)
            assert row["n_fcl_checked"] == len(checked)
            assert row["rejection_rate"] == pytest.approx(n_rej / len(checked))
        for planner in PLANNERS:
            assert summary.loc[(system, "paper", planner), "speedup_pbrm_star"] == pytest.approx(
                medians[planner] / medians["pbrm_star"])
    # the cases the spec plants
    assert summary.loc[("sc3", "paper", "prm_star_fcl"), "success_rate"] == pytest.approx(5 / 6)
    assert summary.loc[("sc3", "paper", "pbrm_star"), "rejection_rate"] == pytest.approx(1 / 6)
    assert summary.loc[("sc3", "paper", "pbrm_star"), "n_common"] == 5
    assert summary.loc[("mr", "paper", "pbrm_star"), "n_fcl_checked"] == 5
    assert summary.loc[("mr", "paper", "pbrm_star"), "rejection_rate"] == 0


def test_run_report_writes_tables_with_paper_values_and_ours(results, tmp_path, caplog):
    root, _ = results
    tables, figures = tmp_path / "tables", tmp_path / "figures"
    with caplog.at_level(logging.WARNING, logger="nscdf.report.benchmark"):
        out = run_report(root, tables, figures)
    # only the paper setting exists: nothing written for cluttered, and that is logged
    assert sorted(p.name for p in tables.iterdir()) == [
        "benchmark_paper.csv", "benchmark_paper.md", "benchmark_paper.tex"]
    assert "sc3/cluttered" in caplog.text and "sc4/paper" in caplog.text
    assert "sc3/cluttered" in out["missing"]
    summary = out["summary"].set_index(["system", "planner"])
    md = (tables / "benchmark_paper.md").read_text()
    tex = (tables / "benchmark_paper.tex").read_text()
    for system in SYSTEMS:
        paper = PAPER_STATIC_RESULTS[system]
        for planner, row in (("pbrm_star", "PBRM*"), ("prm_star_fcl", "PRM*")):
            ours = summary.loc[(system, planner)]
            for text in (md, tex):
                assert f"({paper[row][0]:.2f})" in text and f"({paper[row][1]:.2f})" in text
                assert f"{ours['time_ms_mean']:.2f}" in text
                assert f"{ours['time_ms_median']:.2f}" in text
                assert f"{ours['length_mean']:.2f}" in text
    assert "\\begin{tabular}" in tex and "PBRM$^\\star$" in tex
    with open(tables / "benchmark_paper.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(SYSTEMS) * len(PLANNERS)
    for r in rows:
        ours = summary.loc[(r["system"], r["planner"])]
        assert float(r["time_ms_median"]) == pytest.approx(ours["time_ms_median"])
        assert float(r["paper_time_ms_mean"]) == PAPER_STATIC_RESULTS[r["system"]][r["paper_row"]][0]
    # figures: valid PNG and PDF files
    names = sorted(p.name for p in figures.iterdir())
    assert names == ["benchmark_paper_length.pdf", "benchmark_paper_length.png",
                     "benchmark_paper_time.pdf", "benchmark_paper_time.png"]
    for name in names:
        data = (figures / name).read_bytes()
        assert data.startswith(PNG if name.endswith(".png") else b"%PDF")
    assert not any(p.name.endswith(".tmp") for p in [*tables.iterdir(), *figures.iterdir()])


def test_cluttered_setting_has_no_paper_values(tmp_path):
    root = tmp_path / "results"
    _write(root, _spec(), setting="cluttered")
    out = write_tables(summarise(load_runs(root)), tmp_path / "t")
    assert list(out) == ["cluttered"]
    md = out["cluttered"]["md"].read_text()
    assert "(1014.36)" not in md and "no paper values" in md


def test_empty_results_dir_raises_clear_error(tmp_path):
    (tmp_path / "sc3" / "runs" / "paper").mkdir(parents=True)
    with pytest.raises(FileNotFoundError, match="no benchmark runs.*benchmark stage"):
        run_report(tmp_path, tmp_path / "tables", tmp_path / "figures")
    assert not (tmp_path / "tables").exists()


def test_stage_script(results, monkeypatch):
    root, _ = results
    monkeypatch.chdir(root.parent)
    Path("params.yaml").write_text("seed: 0\n")
    stage = runpy.run_path(str(Path(__file__).parents[1] / "stages" / "report.py"))
    stage["main"](["seed=1"])
    assert Path("results/tables/benchmark_paper.md").is_file()
    assert Path("results/figures/benchmark_paper_time.png").read_bytes().startswith(PNG)
    with pytest.raises(ValueError, match="unknown params key"):
        stage["main"](["nope=1"])
