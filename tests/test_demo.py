"""The main job end to end on the bundled data: pairs, smoke training, export, evaluation."""

from __future__ import annotations

import csv
from pathlib import Path

from r2c.cli import main


def test_demo_runs_end_to_end(tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    onnx = tmp_path / "smoke.onnx"
    code = main(["demo", "--pairs", str(tmp_path / "pairs"), "--run-dir", str(tmp_path / "run"),
                 "--onnx", str(onnx), "--out", str(out), "--workers", "1"])
    assert code == 0
    assert (tmp_path / "pairs" / "manifest.json").is_file()
    assert (tmp_path / "run" / "val_metrics.json").is_file()
    assert onnx.stat().st_size > 0
    with (out / "eval-demo-smoke" / "summary.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    # The set has references: both reference baselines run.
    assert {r["method"] for r in rows} == {"raw", "rerender", "telea", "ref-fill", "ref-fill-shaded", "r2c"}
    assert (out / "eval-demo-smoke" / "metrics.png").stat().st_size > 0
    printed = capsys.readouterr().out
    assert "stage times:" in printed
    # One summary at the end, not the per-family tables of every evaluation; the final screen fits 40 lines.
    final = printed[printed.index("r2c demo: PSNR"):].splitlines()
    assert len(final) <= 40
    header = next(line for line in final if line.startswith("| displacement"))
    assert "telea" in header and "ref-fill" in header and "demo-smoke" in header
    assert "r2c-fast-ref-libero" in header  # the shipped models are compared too
    assert "### shift" not in printed  # the per-family tables stay in the output folders
    assert sum(line.startswith("| 0") for line in final) >= 3  # displacement groups of the bundled set


def test_summary_table_pools_families_by_views(tmp_path: Path) -> None:
    from r2c.demo_summary import summary_table

    fields = ["family", "displacement", "method", "views", "psnr", "ssim"]

    def write(folder: Path, rows: list[tuple]) -> Path:
        folder.mkdir()
        with (folder / "summary.csv").open("w", newline="") as handle:
            w = csv.writer(handle)
            w.writerow(fields)
            w.writerows(rows)
        return folder

    a = write(tmp_path / "a", [
        ("shift", 0.1, "telea", 3, 20.0, 0.8), ("orbit", 0.3, "telea", 1, 24.0, 0.6),
        ("shift", 0.1, "r2c", 3, 22.0, 0.9), ("orbit", 0.3, "r2c", 1, 26.0, 0.7),
        ("shift", 0.9, "telea", 2, 15.0, 0.5), ("shift", 0.9, "r2c", 2, 17.0, 0.6),
    ])  # fmt: skip
    b = write(tmp_path / "b", [("shift", 0.1, "telea", 3, 20.0, 0.8), ("shift", 0.1, "r2c", 3, 30.0, 1.0)])
    table = summary_table([("model-a", a), ("model-b", b)]).splitlines()
    assert table[0] == "| displacement | telea | model-a | model-b |"
    small = next(line for line in table if line.startswith("| 0.1-0.3 m"))
    assert small == "| 0.1-0.3 m | 21.00 / 0.750 | 23.00 / 0.850 | 30.00 / 1.000 |"  # (3*20 + 1*24) / 4 = 21
    large = next(line for line in table if line.startswith("| 0.7-0.9 m"))
    assert large.endswith("| 15.00 / 0.500 | 17.00 / 0.600 | - |")
    assert not any(line.startswith("| 0 m") for line in table)  # no unshifted views: no row
