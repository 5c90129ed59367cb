"""Benchmark report: tables and figures of paper Table "tab:static:results" from the MCAP logs.

Reads only the run logs (docs/design.md, "MCAP log"; :func:`nscdf.bench.log.read_runs`),
never the planners. Layout read: ``<results>/<system>/runs/<setting>/<label>.mcap`` with
``setting`` in ``paper`` | ``cluttered`` and ``label`` one of :data:`PLANNER_ORDER` (the
``planner`` field of every ``/query`` message equals the label).

Pipeline (raw records and summaries kept separate; tables and figures read summaries or
per-query records, never the planners):

1. :func:`load_runs` -> one row per query (the log reader's columns plus ``setting``).
2. :func:`summarise` -> one row per ``(system, setting, planner)``: counts, success rate,
   median / p95 / mean query time over the planner's own successes, mean length over own
   successes and over the *common* queries (those every planner of that
   ``(system, setting)`` solved), the exact checker's rejection rate among successes, and
   the speed-up of PBRM* (``median time of this planner / median time of pbrm_star``).
3. :func:`write_tables` -> ``benchmark_<setting>.{md,tex,csv}`` in the paper's layout
   (systems as column groups, planners as rows; for the ``paper`` setting the paper's mean
   values in parentheses beside ours).
4. :func:`write_figures` -> ``benchmark_<setting>_time.{png,pdf}`` (per-system box plots of
   query time, log axis) and ``benchmark_<setting>_length.{png,pdf}`` (length relative to
   PRM* on the common queries).

:func:`run_report` does all four. Every file is written atomically (temporary sibling,
then ``os.replace``).

Example:
    >>> paths = run_report("results", "results/tables", "results/figures")  # doctest: +SKIP
"""

from __future__ import annotations

import csv
import io
import logging
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from nscdf.bench.log import read_runs
from nscdf.io import atomic_write_bytes, atomic_write_text

__all__ = [
    "EXPECTED_SETTINGS",
    "EXPECTED_SYSTEMS",
    "PAPER_STATIC_RESULTS",
    "PLANNER_ORDER",
    "SUMMARY_COLUMNS",
    "load_runs",
    "paper_row",
    "run_report",
    "summarise",
    "write_figures",
    "write_tables",
]

log = logging.getLogger(__name__)

#: Paper Table "tab:static:results" (mean values): system -> paper row -> (time [ms], length).
PAPER_STATIC_RESULTS: dict[str, dict[str, tuple[float, float]]] = {
    "mr": {"PBRM": (0.62, 2.37), "PBRM*": (2.77, 1.71), "PRM": (115.58, 2.04), "PRM*": (1014.36, 1.84)},
    "sc3": {"PBRM": (1.85, 2.20), "PBRM*": (4.59, 1.78), "PRM": (111.72, 1.86), "PRM*": (1013.29, 1.66)},
    "sc4": {"PBRM": (3.92, 2.94), "PBRM*": (7.84, 2.49), "PRM": (119.74, 2.63), "PRM*": (1015.21, 2.24)},
    "wd": {"PBRM": (0.95, 1.31), "PBRM*": (3.19, 1.19), "PRM": (122.86, 1.36), "PRM*": (1019.46, 1.24)},
}
#: Systems in the paper's column order; others found in the logs follow, sorted.
EXPECTED_SYSTEMS: tuple[str, ...] = ("mr", "sc3", "sc4", "wd")
EXPECTED_SETTINGS: tuple[str, ...] = ("paper", "cluttered")
#: Planner labels in row order; unknown labels follow, sorted.
PLANNER_ORDER: tuple[str, ...] = (
    "pbrm",
    "pbrm_star",
    "pbrm_star_shortcut",
    "prm_fcl",
    "prm_batched",
    "prm_fastest",
    "prm_star_fcl",
    "prm_star_batched",
    "prm_star_fastest",
)
#: Settings whose tables show the paper's numbers (the paper has no cluttered experiment).
PAPER_SETTINGS: tuple[str, ...] = ("paper",)
#: Reference for the relative-length figure, first present wins.
_PRM_STAR_REFERENCES = ("prm_star_fcl", "prm_star_fastest", "prm_star_batched")

SUMMARY_COLUMNS: tuple[str, ...] = (
    "system",
    "setting",
    "planner",
    "n",
    "n_success",
    "success_rate",
    "time_ms_median",
    "time_ms_p95",
    "time_ms_mean",
    "length_mean",
    "n_common",
    "length_common_mean",
    "n_fcl_checked",
    "n_rejected",
    "rejection_rate",
    "speedup_pbrm_star",
)
_KEY = ["system", "setting", "world_id", "query_id"]
_REQUIRED = ("system", "setting", "planner", "world_id", "query_id", "success", "length",
             "time_ms", "fcl_collision_free")


# --------------------------------------------------------------------------------------
# naming and ordering
# --------------------------------------------------------------------------------------


def paper_row(label: str) -> str | None:
    """The paper's row for a planner label: ``pbrm`` -> PBRM, ``pbrm_star`` -> PBRM*,
    ``prm_<checker>`` -> PRM, ``prm_star_<checker>`` -> PRM* (``None`` if unknown)."""
    if label == "pbrm":
        return "PBRM"
    if label == "pbrm_star":
        return "PBRM*"
    if label == "prm_star" or label.startswith("prm_star_"):
        return "PRM*"
    if label == "prm" or label.startswith("prm_"):
        return "PRM"
    return None


def _display(label: str, tex: bool = False) -> str:
    row = paper_row(label)
    if row is None and label.startswith("pbrm_star_"):  # a PBRM* variant of ours
        name = f"PBRM* ({label[len('pbrm_star_'):]})"
    elif row is None:
        name = label
    else:
        prefix = "pbrm" if row.startswith("PBRM") else "prm"
        prefix += "_star" if row.endswith("*") else ""
        variant = label[len(prefix) + 1:] if label != prefix else ""
        name = row + (f" ({variant})" if variant else "")
    if tex:
        name = name.replace("*", r"$^\star$").replace("_", r"\_")
    return name


def _order(values, preferred: Sequence[str]) -> list[str]:
    values = set(values)
    return [v for v in preferred if v in values] + sorted(v for v in values if v not in preferred)


# --------------------------------------------------------------------------------------
# loading
# --------------------------------------------------------------------------------------


def load_runs(results_dir: str | os.PathLike = "results") -> pd.DataFrame:
    """Every ``<results_dir>/*/runs/*/*.mcap`` as one DataFrame, one row per query.

    Columns: those of :func:`nscdf.bench.log.read_runs` plus ``setting`` (the name of the
    folder holding the file). Files with no queries are skipped with a warning; a file whose
    ``planner``/``system`` fields disagree with its path is reported but kept (the fields
    win).

    Raises:
        FileNotFoundError: no run file at all under ``results_dir``.
        ValueError: a file cannot be read, or no file holds any query.
    """
    root = Path(results_dir)
    files = sorted(root.glob("*/runs/*/*.mcap"))
    stray = sorted(root.glob("*/runs/*.mcap"))
    if stray:
        log.warning("ignoring %d run file(s) outside a setting folder (expected "
                    "<system>/runs/<setting>/<label>.mcap): %s", len(stray),
                    ", ".join(str(p) for p in stray))
    if not files:
        raise FileNotFoundError(
            f"no benchmark runs under {root}/<system>/runs/<setting>/<label>.mcap; "
            "run the benchmark stage first")
    frames = []
    for f in files:
        try:
            df = read_runs(f)
        except Exception as exc:  # the reader's errors rarely name the file
            raise ValueError(f"{f}: cannot read benchmark log: {exc}") from exc
        if df.empty:
            log.warning("%s holds no queries; skipped", f)
            continue
        setting, system = f.parent.name, f.parent.parent.parent.name
        planners = set(df["planner"])
        if planners != {f.stem}:
            log.warning("%s: planner field(s) %s differ from the file label %r",
                        f, sorted(planners), f.stem)
        systems = set(df["system"])
        if systems != {system}:
            log.warning("%s: system field(s) %s differ from the folder %r", f, sorted(systems), system)
        df["setting"] = setting
        frames.append(df)
    if not frames:
        raise ValueError(f"the {len(files)} run file(s) under {root} hold no queries")
    df = pd.concat(frames, ignore_index=True, sort=False)
    dup = df.duplicated(["system", "setting", "planner", "world_id", "query_id"], keep=False)
    if dup.any():
        log.warning("%d query record(s) appear more than once for the same planner; all are kept",
                    int(dup.sum()))
    return df


def _log_missing(df: pd.DataFrame) -> list[str]:
    """Log (and return) the expected systems, settings and planners that have no runs."""
    missing = []
    present = set(zip(df["system"], df["setting"]))
    systems = _order(set(df["system"]) | set(EXPECTED_SYSTEMS), EXPECTED_SYSTEMS)
    for system in systems:
        for setting in EXPECTED_SETTINGS:
            if (system, setting) not in present:
                missing.append(f"{system}/{setting}")
                continue
            have = set(df.loc[(df["system"] == system) & (df["setting"] == setting), "planner"])
            for label in PLANNER_ORDER:
                if label not in have:
                    missing.append(f"{system}/{setting}/{label}")
    if missing:
        log.warning("no runs for: %s (reporting what exists)", ", ".join(missing))
    return missing


# --------------------------------------------------------------------------------------
# summary
# --------------------------------------------------------------------------------------


def _common_keys(df: pd.DataFrame) -> pd.DataFrame:
    """``(system, setting, world_id, query_id)`` solved by every planner of its
    ``(system, setting)``."""
    solved = (df[df["success"]].groupby(_KEY, sort=False)["planner"].nunique()
              .rename("n_solved").reset_index())
    n_planners = (df.groupby(["system", "setting"], sort=False)["planner"].nunique()
                  .rename("n_planners").reset_index())
    m = solved.merge(n_planners, on=["system", "setting"])
    return m.loc[m["n_solved"] >= m["n_planners"], _KEY].reset_index(drop=True)


def _is_common(df: pd.DataFrame) -> pd.Series:
    common = _common_keys(df)
    common["_common"] = True
    merged = df[_KEY].merge(common, on=_KEY, how="left")
    return pd.Series(merged["_common"].fillna(False).astype(bool).to_numpy(), index=df.index)


def _mean(x) -> float:
    x = np.asarray(x, dtype=float)
    return float(x.mean()) if x.size else math.nan


def summarise(df: pd.DataFrame) -> pd.DataFrame:
    """One row per ``(system, setting, planner)`` (:data:`SUMMARY_COLUMNS`).

    - ``n``, ``n_success``, ``success_rate = n_success / n``.
    - ``time_ms_median``, ``time_ms_p95`` (linear interpolation), ``time_ms_mean``: over the
      planner's successful queries (the time to return a path, as in the paper).
    - ``length_mean``: mean length over own successes (the paper's "Length").
    - ``n_common``, ``length_common_mean``: over the queries every planner of the
      ``(system, setting)`` solved, keyed by ``(world_id, query_id)``.
    - ``n_fcl_checked``, ``n_rejected``, ``rejection_rate``: among successes with an exact
      verdict, the fraction with ``fcl_collision_free`` False (NaN if none was checked).
    - ``speedup_pbrm_star``: ``time_ms_median / time_ms_median(pbrm_star)`` of the same
      ``(system, setting)``: how many times faster PBRM* is (1 for PBRM* itself, NaN if
      there is no PBRM* run).

    Statistics of an empty set are NaN. Rows are ordered by system, setting and
    :data:`PLANNER_ORDER`.
    """
    missing = [c for c in _REQUIRED if c not in df.columns]
    if missing:
        raise ValueError(f"run records lack column(s) {', '.join(missing)} (use load_runs)")
    if df.empty:
        return pd.DataFrame(columns=list(SUMMARY_COLUMNS))
    df = df.copy()
    df["success"] = df["success"].astype(bool)
    common = _is_common(df)
    rows = []
    for (system, setting, planner), g in df.groupby(["system", "setting", "planner"], sort=False):
        ok = g[g["success"]]
        t = ok["time_ms"].to_numpy(dtype=float)
        fcl = ok["fcl_collision_free"]
        checked = fcl[fcl.notna()]
        n_rejected = int((~checked.astype(bool)).sum())
        rows.append({
            "system": system,
            "setting": setting,
            "planner": planner,
            "n": len(g),
            "n_success": len(ok),
            "success_rate": len(ok) / len(g),
            "time_ms_median": float(np.median(t)) if t.size else math.nan,
            "time_ms_p95": float(np.percentile(t, 95)) if t.size else math.nan,
            "time_ms_mean": _mean(t),
            "length_mean": _mean(ok["length"]),
            "n_common": int(common[ok.index].sum()),
            "length_common_mean": _mean(ok.loc[common[ok.index], "length"]),
            "n_fcl_checked": len(checked),
            "n_rejected": n_rejected,
            "rejection_rate": n_rejected / len(checked) if len(checked) else math.nan,
        })
    out = pd.DataFrame(rows)
    ref = out[out["planner"] == "pbrm_star"].set_index(["system", "setting"])["time_ms_median"]
    ref_t = ref.reindex(pd.MultiIndex.from_frame(out[["system", "setting"]])).to_numpy()
    out["speedup_pbrm_star"] = out["time_ms_median"].to_numpy() / ref_t
    out["_s"] = out["system"].map({s: i for i, s in enumerate(_order(out["system"], EXPECTED_SYSTEMS))})
    out["_e"] = out["setting"].map({s: i for i, s in enumerate(_order(out["setting"], EXPECTED_SETTINGS))})
    out["_p"] = out["planner"].map({s: i for i, s in enumerate(_order(out["planner"], PLANNER_ORDER))})
    out = out.sort_values(["_s", "_e", "_p"]).drop(columns=["_s", "_e", "_p"])
    return out.reset_index(drop=True)[list(SUMMARY_COLUMNS)]


# --------------------------------------------------------------------------------------
# tables
# --------------------------------------------------------------------------------------


def _fmt(v, digits: int = 2) -> str | None:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return None
    return f"{v:.{digits}f}"


def _paper(system: str, planner: str, setting: str) -> tuple[float, float] | None:
    if setting not in PAPER_SETTINGS:
        return None
    row = paper_row(planner)
    return PAPER_STATIC_RESULTS.get(system, {}).get(row) if row else None


def _cells(s: pd.DataFrame, system: str, planner: str, setting: str, dash: str,
           bold) -> list[str]:
    """[time mean (paper), time median, length (paper), length common] for one cell group."""
    r = s[(s["system"] == system) & (s["planner"] == planner)]
    paper = _paper(system, planner, setting)
    if r.empty:
        vals = [None] * 4
        best = [False] * 4
    else:
        r = r.iloc[0]
        vals = [_fmt(r["time_ms_mean"]), _fmt(r["time_ms_median"]), _fmt(r["length_mean"]),
                _fmt(r["length_common_mean"])]
        sub = s[s["system"] == system]
        best = [r[c] == sub[c].min() and math.isfinite(r[c])
                for c in ("time_ms_mean", "time_ms_median", "length_mean", "length_common_mean")]
    out = []
    for i, (v, b) in enumerate(zip(vals, best)):
        text = dash if v is None else (bold(v) if b else v)
        if paper is not None and i in (0, 2):
            text += f" ({paper[0 if i == 0 else 1]:.2f})"
        out.append(text)
    return out


_GROUP = ("Time [ms] mean", "Time [ms] median", "Length [-]", "Length common [-]")


def _md(summary: pd.DataFrame, setting: str) -> str:
    s = summary[summary["setting"] == setting]
    systems = _order(s["system"], EXPECTED_SYSTEMS)
    planners = _order(s["planner"], PLANNER_ORDER)
    with_paper = setting in PAPER_SETTINGS
    lines = [f"# Benchmark, setting `{setting}` (paper Table tab:static:results)", ""]
    lines.append(
        "Time over each planner's own successful queries; Length = mean over own successes; "
        "Length common = mean over the queries every planner of that system solved. "
        + ("Cells: ours (paper); the paper reports means, and its PRM/PRM* rows are shown "
           "beside every checker variant. " if with_paper else
           "The paper has no such experiment, so no paper values. ")
        + "Bold: best of ours per system.")
    lines.append("")
    for system in systems:
        lines += [f"## {system.upper()}", "",
                  "| Planner | " + " | ".join(_GROUP) + " |",
                  "|---|" + "---:|" * len(_GROUP)]
        for p in planners:
            cells = _cells(s, system, p, setting, "–", lambda v: f"**{v}**")
            lines.append(f"| {_display(p)} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += ["## Details", "",
              ("| System | Planner | n | Success [%] | Rejected by FCL [%] | Median [ms] "
               "| p95 [ms] | Mean [ms] | Length [-] | Common n | Length common [-] "
               "| PBRM* speed-up [x] |"),
              "|---|---|" + "---:|" * 10]
    for _, r in s.iterrows():
        def f(v, d=2):
            return _fmt(v, d) or "–"
        lines.append(
            f"| {r['system'].upper()} | {_display(r['planner'])} | {int(r['n'])} | "
            f"{f(100 * r['success_rate'], 1)} | {f(100 * r['rejection_rate'], 1)} | "
            f"{f(r['time_ms_median'])} | {f(r['time_ms_p95'])} | {f(r['time_ms_mean'])} | "
            f"{f(r['length_mean'])} | {int(r['n_common'])} | {f(r['length_common_mean'])} | "
            f"{f(r['speedup_pbrm_star'], 1)} |")
    lines.append("")
    return "\n".join(lines)


def _tex(summary: pd.DataFrame, setting: str) -> str:
    s = summary[summary["setting"] == setting]
    systems = _order(s["system"], EXPECTED_SYSTEMS)
    planners = _order(s["planner"], PLANNER_ORDER)
    with_paper = setting in PAPER_SETTINGS
    k = len(_GROUP)
    caption = (f"Benchmark, setting \\texttt{{{setting}}}: time over own successes (mean and "
               "median), mean length over own successes and over the queries all planners "
               "solved (common)." + (" Cells: ours (paper)." if with_paper else ""))
    out = [r"\begin{table}[t]", r"\centering", rf"\caption{{{caption}}}",
           rf"\label{{tab:static:results:{setting}}}",
           r"\begin{tabular}{l|" + "|".join(["c" * k] * min(2, len(systems))) + "}"]
    head = ["Time [ms]", "Median [ms]", "Length [-]", "Common [-]"]
    for b in range(0, len(systems), 2):
        block = systems[b:b + 2]
        if b:
            out.append(r"\midrule")
        out.append(" & " + " & ".join(rf"\multicolumn{{{k}}}{{c}}{{\textbf{{{x.upper()}}}}}"
                                      for x in block) + r" \\")
        out.append(r"\midrule")
        out.append(" & " + " & ".join(head * len(block)) + r" \\")
        out.append(r"\midrule")
        for p in planners:
            cells = []
            for system in block:
                cells += _cells(s, system, p, setting, "--", lambda v: rf"\textbf{{{v}}}")
            if len(block) < min(2, len(systems)):
                cells += [""] * k
            out.append(_display(p, tex=True) + " & " + " & ".join(cells) + r" \\")
    out += [r"\end{tabular}", r"\end{table}", ""]
    return "\n".join(out)


def _csv(summary: pd.DataFrame, setting: str) -> str:
    s = summary[summary["setting"] == setting]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    header = [*SUMMARY_COLUMNS, "paper_row", "paper_time_ms_mean", "paper_length_mean"]
    w.writerow(header)
    for _, r in s.iterrows():
        paper = _paper(r["system"], r["planner"], setting)
        row = []
        for c in SUMMARY_COLUMNS:
            v = r[c]
            if isinstance(v, (float, np.floating)):
                row.append("" if not math.isfinite(v) else repr(float(v)))
            else:
                row.append(str(v))
        row += [paper_row(r["planner"]) or "",
                "" if paper is None else f"{paper[0]:g}", "" if paper is None else f"{paper[1]:g}"]
        w.writerow(row)
    return buf.getvalue()


def write_tables(summary: pd.DataFrame, out_dir: str | os.PathLike) -> dict[str, dict[str, Path]]:
    """Write ``benchmark_<setting>.{md,tex,csv}`` for every setting in ``summary``.

    Args:
        summary: the result of :func:`summarise`.
        out_dir: destination folder (``results/tables``), created if needed.

    Returns:
        ``{setting: {"md": path, "tex": path, "csv": path}}``.
    """
    out_dir = Path(out_dir)
    written = {}
    for setting in _order(summary["setting"], EXPECTED_SETTINGS):
        paths = {ext: out_dir / f"benchmark_{setting}.{ext}" for ext in ("md", "tex", "csv")}
        atomic_write_text(paths["md"], _md(summary, setting))
        atomic_write_text(paths["tex"], _tex(summary, setting))
        atomic_write_text(paths["csv"], _csv(summary, setting))
        written[setting] = paths
    return written


# --------------------------------------------------------------------------------------
# figures
# --------------------------------------------------------------------------------------


def _new_figure(n_panels: int):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(max(3.6 * n_panels, 4.0), 4.2), layout="constrained")
    FigureCanvasAgg(fig)  # explicit Agg canvas: no pyplot, no global backend state
    axes = fig.subplots(1, n_panels, squeeze=False)[0]
    return fig, axes


def _save(fig, stem: Path) -> dict[str, Path]:
    out = {}
    for ext, meta in (("png", {"Software": None}), ("pdf", {"CreationDate": None, "Producer": None})):
        buf = io.BytesIO()
        fig.savefig(buf, format=ext, dpi=150, metadata=meta)
        path = stem.with_name(f"{stem.name}.{ext}")
        atomic_write_bytes(path, buf.getvalue())
        out[ext] = path
    return out


def _boxes(ax, data: list[np.ndarray], labels: list[str]) -> None:
    pos = [i + 1 for i, d in enumerate(data) if len(d)]
    if pos:
        ax.boxplot([data[i - 1] for i in pos], positions=pos, widths=0.6, showfliers=True,
                   flierprops={"markersize": 3})
    ax.set_xticks(range(1, len(labels) + 1))
    ax.set_xticklabels([f"{lab}\n(n={len(d)})" for lab, d in zip(labels, data)],
                       rotation=60, ha="right", fontsize=7)
    ax.set_xlim(0.4, len(labels) + 0.6)
    ax.grid(axis="y", alpha=0.3, which="both")


def _time_figure(df: pd.DataFrame, setting: str):
    d = df[(df["setting"] == setting) & df["success"]]
    systems = _order(df.loc[df["setting"] == setting, "system"], EXPECTED_SYSTEMS)
    fig, axes = _new_figure(len(systems))
    for ax, system in zip(axes, systems):
        sub = df[(df["setting"] == setting) & (df["system"] == system)]
        planners = _order(sub["planner"], PLANNER_ORDER)
        ok = d[d["system"] == system]
        data = [ok.loc[ok["planner"] == p, "time_ms"].to_numpy(dtype=float) for p in planners]
        data = [x[x > 0] for x in data]  # a log axis cannot show 0 ms
        _boxes(ax, data, [_display(p) for p in planners])
        if any(len(x) for x in data):
            ax.set_yscale("log")
        ax.set_title(system.upper())
        ax.set_ylabel("query time [ms] (successes)")
    fig.suptitle(f"Query time, setting {setting}")
    return fig


def _length_figure(df: pd.DataFrame, setting: str):
    d = df[df["setting"] == setting].copy()
    d = d[_is_common(d) & d["success"]]
    systems = _order(df.loc[df["setting"] == setting, "system"], EXPECTED_SYSTEMS)
    fig, axes = _new_figure(len(systems))
    for ax, system in zip(axes, systems):
        ax.set_title(system.upper())
        planners = _order(df.loc[(df["setting"] == setting) & (df["system"] == system), "planner"],
                          PLANNER_ORDER)
        ref = next((p for p in _PRM_STAR_REFERENCES if p in planners),
                   next((p for p in planners if paper_row(p) == "PRM*"), None))
        sub = d[d["system"] == system]
        if ref is None or sub.empty:
            why = "no PRM* run" if ref is None else "no query solved by every planner"
            log.warning("length figure %s/%s: %s", system, setting, why)
            ax.text(0.5, 0.5, why, ha="center", va="center", transform=ax.transAxes)
            ax.set_xticks([])
            ax.set_yticks([])
            continue
        base = (sub[sub["planner"] == ref].drop_duplicates(["world_id", "query_id"])
                .set_index(["world_id", "query_id"])["length"])
        base = base[base > 0]
        others = [p for p in planners if p != ref]
        data = []
        for p in others:
            own = sub[sub["planner"] == p].set_index(["world_id", "query_id"])["length"]
            r = own / base.reindex(own.index)
            data.append(r[np.isfinite(r)].to_numpy(dtype=float))
        _boxes(ax, data, [_display(p) for p in others])
        ax.axhline(1.0, color="0.3", lw=0.8, ls="--")
        ax.set_ylabel(f"length / length of {_display(ref)}")
    fig.suptitle(f"Path length relative to PRM* on common queries, setting {setting}")
    return fig


def write_figures(df: pd.DataFrame, out_dir: str | os.PathLike) -> dict[str, dict[str, Path]]:
    """Write the time and length figures of every setting in ``df`` (PNG and PDF).

    Args:
        df: per-query records (:func:`load_runs`).
        out_dir: destination folder (``results/figures``), created if needed.

    Returns:
        ``{"<setting>_time": {"png": path, "pdf": path}, "<setting>_length": {...}, ...}``.
    """
    out_dir = Path(out_dir)
    df = df.copy()
    df["success"] = df["success"].astype(bool)
    written = {}
    for setting in _order(df["setting"], EXPECTED_SETTINGS):
        for kind, make in (("time", _time_figure), ("length", _length_figure)):
            fig = make(df, setting)
            written[f"{setting}_{kind}"] = _save(fig, out_dir / f"benchmark_{setting}_{kind}")
    return written


# --------------------------------------------------------------------------------------
# all of it
# --------------------------------------------------------------------------------------


def run_report(results_dir: str | os.PathLike = "results",
               tables_dir: str | os.PathLike = "results/tables",
               figures_dir: str | os.PathLike = "results/figures") -> dict[str, Mapping]:
    """Load every run log under ``results_dir``, summarise, write tables and figures.

    Missing systems, settings or planners are logged and left out; the report covers what
    exists.

    Returns:
        ``{"tables": {setting: {ext: path}}, "figures": {name: {ext: path}},
        "summary": DataFrame, "missing": [<system>/<setting>[/<label>], ...]}``.

    Raises:
        FileNotFoundError: no run file under ``results_dir``.
    """
    df = load_runs(results_dir)
    missing = _log_missing(df)
    summary = summarise(df)
    tables = write_tables(summary, tables_dir)
    figures = write_figures(df, figures_dir)
    log.info("benchmark report: %d queries, %d (system, setting, planner) groups -> %s, %s",
             len(df), len(summary), tables_dir, figures_dir)
    return {"tables": tables, "figures": figures, "summary": summary, "missing": missing}
