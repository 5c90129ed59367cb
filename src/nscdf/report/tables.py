"""Tables of the report: the validation table of paper Appendix C (Table "Statistics from
validation obstacles").

:func:`validation_table` writes ``validation.md``, ``validation.tex`` and ``validation.csv``
(atomically) in the paper's layout: rows Accuracy / Recall / Precision [%], one column per
system (SC3, SC4, MR, WD in the paper's order, then any other system present). Markdown
and LaTeX cells read ``ours (paper)``; a first block is the paper's definition (collision
where the field is negative, "without margin"), a second block uses the calibrated safety
margin ("with margin", collision where field < margin; no paper value). The CSV holds the
same numbers as plain values: ``variant, metric, <SYS>, <SYS>_paper, ...``.

Example:
    >>> validation_table({"sc3": json.load(open("results/sc3/validation.json"))},
    ...                  "results/tables")  # doctest: +SKIP
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

from nscdf.io import atomic_write_text

__all__ = ["PAPER_VALIDATION", "load_validation_results", "validation_table"]

#: paper Table (App. C), percent: system -> metric -> value
PAPER_VALIDATION: dict[str, dict[str, float]] = {
    "sc3": {"accuracy": 97, "recall": 98, "precision": 68},
    "sc4": {"accuracy": 98, "recall": 94, "precision": 80},
    "mr": {"accuracy": 100, "recall": 99, "precision": 87},
    "wd": {"accuracy": 98, "recall": 91, "precision": 76},
}
METRICS = (("accuracy", "Accuracy [%]"), ("recall", "Recall [%]"), ("precision", "Precision [%]"))
VARIANTS = (("no_margin", "without margin (field < 0, as in the paper)"),
            ("with_margin", "with margin (field < margin)"))


def _order(systems) -> list[str]:
    paper = [s for s in PAPER_VALIDATION]
    return paper + sorted(s for s in systems if s not in PAPER_VALIDATION)


def _ours(results: dict, system: str, variant: str, metric: str) -> float | None:
    r = results.get(system)
    if r is None:
        return None
    v = r["pooled"][variant].get(metric)
    return None if v is None else 100.0 * float(v)


def _fmt(v: float | None, digits: int = 1) -> str:
    return "–" if v is None else f"{v:.{digits}f}"


def _cell(results, system, variant, metric) -> str:
    ours = _fmt(_ours(results, system, variant, metric))
    paper = PAPER_VALIDATION.get(system, {}).get(metric) if variant == "no_margin" else None
    return f"{ours} ({_fmt(paper, 0)})" if paper is not None else ours


def _margins(results, cols) -> list[str]:
    return [("–" if s not in results else f"{float(results[s]['margin']):.4g}") for s in cols]


def _markdown(results: dict, cols: list[str]) -> str:
    head = "| System | " + " | ".join(f"**{s.upper()}**" for s in cols) + " |"
    rule = "|---|" + "---|" * len(cols)
    lines = ["# Statistics from validation obstacles (paper App. C)", "",
             "Cells: ours (paper). Pooled over all grid points of all validation obstacles.", ""]
    for variant, title in VARIANTS:
        lines += [f"## {title}", "", head, rule]
        for key, label in METRICS:
            lines.append(f"| {label} | " + " | ".join(_cell(results, s, variant, key) for s in cols) + " |")
        if variant == "with_margin":
            lines.append("| Margin | " + " | ".join(_margins(results, cols)) + " |")
        lines.append("")
    lines += ["## Setup", "", head, rule]
    for key, label in (("n_obstacles", "Obstacles"), ("grid", "Grid points per axis"),
                       ("n_grid_points", "Grid points"), ("truth", "Truth")):
        lines.append(f"| {label} | " + " | ".join(str(results[s][key]) if s in results else "–"
                                                for s in cols) + " |")
    return "\n".join(lines) + "\n"


def _tex(results: dict, cols: list[str]) -> str:
    out = [r"\begin{table}[H]", r"\centering",
           r"\caption{Statistics from validation obstacles: ours (paper).}",
           r"\label{tab:inference:ours}",
           r"\begin{tabular}{l" + "c" * len(cols) + "}",
           "System & " + " & ".join(rf"\textbf{{{s.upper()}}}" for s in cols) + r" \\",
           r"\midrule"]
    for i, (variant, title) in enumerate(VARIANTS):
        if i:
            out.append(r"\midrule")
        out.append(rf"\multicolumn{{{len(cols) + 1}}}{{l}}{{\emph{{{title.replace('<', '$<$')}}}}} \\")
        for key, label in METRICS:
            row = [_cell(results, s, variant, key).replace("–", "--") for s in cols]
            out.append(label.replace("%", r"\%") + " & " + " & ".join(row) + r" \\")
        if variant == "with_margin":
            out.append("Margin & " + " & ".join(m.replace("–", "--") for m in _margins(results, cols)) + r" \\")
    out += [r"\end{tabular}", r"\end{table}"]
    return "\n".join(out) + "\n"


def _csv(results: dict, cols: list[str]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    header = ["variant", "metric"]
    for s in cols:
        header += [s.upper(), f"{s.upper()}_paper"]
    w.writerow(header)
    for variant, _ in VARIANTS:
        for key, _ in METRICS:
            row = [variant, key]
            for s in cols:
                ours = _ours(results, s, variant, key)
                paper = PAPER_VALIDATION.get(s, {}).get(key) if variant == "no_margin" else None
                row += ["" if ours is None else f"{ours:.4f}", "" if paper is None else f"{paper:g}"]
            w.writerow(row)
    return buf.getvalue()


def validation_table(results: dict[str, dict], out_dir: str | Path) -> dict[str, Path]:
    """Write the validation table (ours beside the paper's) as Markdown, LaTeX and CSV.

    Args:
        results: system id -> dict returned by
            :func:`nscdf.learn.validation.validate_system` (``results/<system>/validation.json``).
        out_dir: destination folder (``results/tables``).

    Returns:
        ``{"md": path, "tex": path, "csv": path}``.
    """
    for s, r in results.items():
        if "pooled" not in r or "margin" not in r:
            raise ValueError(f"validation result of {s!r} lacks 'pooled'/'margin'; not from validate_system")
    out_dir = Path(out_dir)
    cols = _order(results)
    paths = {ext: out_dir / f"validation.{ext}" for ext in ("md", "tex", "csv")}
    atomic_write_text(paths["md"], _markdown(results, cols))
    atomic_write_text(paths["tex"], _tex(results, cols))
    atomic_write_text(paths["csv"], _csv(results, cols))
    return paths


def load_validation_results(results_dir: str | Path = "results") -> dict[str, dict]:
    """``{system: validation dict}`` from every ``<results_dir>/*/validation.json``."""
    out = {}
    for p in sorted(Path(results_dir).glob("*/validation.json")):
        out[p.parent.name] = json.loads(p.read_text())
    return out
