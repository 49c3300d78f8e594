"""The final screen of `r2c demo`: each model against Telea and ref-fill, one table, from the evaluations' CSVs.

Each `r2c eval` of the demo writes ``summary.csv`` (mean PSNR/SSIM per family, displacement and method). This
module pools the families (weighted by their view counts) into displacement groups and prints one row per group:
the baselines once, then every model's own method (``r2c``: for a reference-guided model, with the scene's
reference). The per-family tables stay in each evaluation's folder.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

# Displacement groups (metres, inclusive bounds) of the summary: no move, small, medium, large.
GROUPS: tuple[tuple[str, float, float], ...] = (
    ("0 m", 0.0, 0.0),
    ("0.1-0.3 m", 0.05, 0.35),
    ("0.4-0.6 m", 0.35, 0.65),
    ("0.7-0.9 m", 0.65, 1.0),
)
BASELINES = ("telea", "ref-fill", "ref-fill-shaded")


def _read(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def _pooled(rows: list[dict[str, str]], method: str, lo: float, hi: float) -> tuple[float, float] | None:
    """View-weighted mean (PSNR dB, SSIM) of ``method`` over the rows whose displacement is in [lo, hi]."""
    picked = [r for r in rows if r["method"] == method and lo - 1e-9 <= float(r["displacement"]) <= hi + 1e-9]
    views = sum(int(r["views"]) for r in picked)
    if views == 0:
        return None
    psnr = sum(float(r["psnr"]) * int(r["views"]) for r in picked) / views
    ssim = sum(float(r["ssim"]) * int(r["views"]) for r in picked) / views
    return psnr, ssim


def summary_table(evaluations: Sequence[tuple[str, Path]]) -> str:
    """A Markdown table: rows = displacement groups, columns = baselines then models, cells "PSNR / SSIM".

    ``evaluations``: (model name, folder of its `r2c eval` output holding summary.csv), in column order. The
    baselines are read from the first evaluation (every evaluation of one set computes the same ones).
    """
    tables = [(name, _read(folder / "summary.csv")) for name, folder in evaluations]
    if not tables:
        return ""
    first = tables[0][1]
    baselines = [m for m in BASELINES if any(r["method"] == m for r in first)]
    columns = [(m, first, m) for m in baselines] + [(name, rows, "r2c") for name, rows in tables]
    lines = ["| displacement | " + " | ".join(c[0] for c in columns) + " |", "|---|" + "---|" * len(columns)]
    for label, lo, hi in GROUPS:
        cells = []
        for _, rows, method in columns:
            value = _pooled(rows, method, lo, hi)
            cells.append("-" if value is None else f"{value[0]:.2f} / {value[1]:.3f}")
        if any(c != "-" for c in cells):
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
