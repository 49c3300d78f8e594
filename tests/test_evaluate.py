"""`r2c eval` on the bundled camera-shift set: reports are written and the baselines behave as geometry says."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from r2c.cli import main
from r2c.evaluation.evaluate import displacement_bin, telea
from r2c.evaluation.metrics import PSNR_CAP_DB, score

SHIFTS = Path(__file__).resolve().parents[1] / "datasets" / "examples" / "shifts-mini"


def _summary(out: Path) -> list[dict[str, str]]:
    with (out / "summary.csv").open() as handle:
        return list(csv.DictReader(handle))


def test_eval_baselines_on_bundled_shift_set(tmp_path: Path, capsys) -> None:
    out = tmp_path / "eval"
    code = main(["eval", str(SHIFTS), "--family", "shift", "--displacements", "0.0", "0.1", "--out", str(out)])
    assert code == 0
    for name in ("views.csv", "summary.csv", "summary.md", "metrics.png"):
        assert (out / name).stat().st_size > 0, name
    assert any((out / "grids").glob("*.png"))
    rows = {(r["displacement"], r["method"]): r for r in _summary(out)}
    # An unshifted camera re-renders exactly: no pixel is missing and the image equals G0.
    assert float(rows[("0.0", "rerender")]["psnr"]) == PSNR_CAP_DB
    assert float(rows[("0.0", "rerender")]["missing_fraction"]) == 0.0
    # A 0.1 m shift leaves holes; inpainting them must beat leaving them black, on the holes themselves.
    assert float(rows[("0.1", "rerender")]["missing_fraction"]) > 0.01
    assert float(rows[("0.1", "telea")]["psnr_missing"]) > float(rows[("0.1", "rerender")]["psnr_missing"]) + 3
    assert "| 0.10 |" in capsys.readouterr().out


def test_eval_refuses_missing_inputs(tmp_path: Path, capsys) -> None:
    assert main(["eval", str(tmp_path / "nope")]) == 2
    assert "not a shift set" in capsys.readouterr().err
    assert main(["eval", str(SHIFTS), "--model", str(tmp_path / "missing.onnx")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_region_metrics_only_see_the_region() -> None:
    rng = np.random.default_rng(0)
    target = rng.integers(0, 256, (40, 48, 3), dtype=np.uint8)
    pred = target.copy()
    region = np.zeros((40, 48), bool)
    region[5:15, 10:30] = True
    pred[~region] = 0  # damage outside the region only
    s = score(pred, target, region)
    assert s.psnr_region == PSNR_CAP_DB and s.psnr < 20


def test_telea_fills_only_missing_pixels_and_bins() -> None:
    image = np.full((32, 32, 3), 120, np.uint8)
    missing = np.zeros((32, 32), bool)
    missing[10:12, :] = True
    image[missing] = 0
    filled = telea(image, missing)
    assert np.array_equal(filled[~missing], image[~missing])
    assert filled[missing].min() > 100
    assert displacement_bin(0.323905) == 0.3 and displacement_bin(0.96279) == 1.0


@pytest.mark.parametrize("name", ["r2c-lite-libero", "r2c-fast-libero"])
def test_shipped_model_keeps_unshifted_views_and_fills_holes(tmp_path: Path, name: str) -> None:
    model = SHIFTS.parents[1].parent / "export" / f"{name}.onnx"
    out = tmp_path / "eval"
    code = main(["eval", str(SHIFTS), "--model", str(model), "--family", "shift", "--displacements", "0.0", "0.1",
                 "--out", str(out)])
    assert code == 0
    rows = {(r["displacement"], r["method"]): r for r in _summary(out)}
    # The bar for an unshifted view: the restorer must leave it intact (>= 35 dB).
    assert float(rows[("0.0", "r2c")]["psnr"]) >= 35.0
    # On a real 0.1 m shift the model must fill the re-render's holes far better than leaving them black.
    assert float(rows[("0.1", "r2c")]["psnr_missing"]) > float(rows[("0.1", "rerender")]["psnr_missing"]) + 8
