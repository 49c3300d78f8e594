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
    assert "stage times:" in printed and "r2c PSNR / SSIM" in printed
