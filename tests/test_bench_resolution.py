"""`r2c bench resolution`: restoring at the policy's size against restoring at the camera's and resizing."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from r2c.benchmarks.resolution import main, run, table
from r2c.errors import R2CError
from r2c.evaluation.shiftset import ShiftSet
from r2c.runtime.restorer import Restorer

ROOT = Path(__file__).resolve().parents[1]
MINI = ROOT / "datasets" / "examples" / "shifts-mini"
MODELS = ROOT / "export"


def _doubled(src: Path, dst: Path) -> None:
    """``src`` at twice its size: every pixel repeated 2x2 (depth too), intrinsics scaled to match, so the same
    cameras see the same scene; area-averaging it back gives the original images exactly."""
    shutil.copytree(src, dst)
    manifest = json.loads((dst / "manifest.json").read_text())
    manifest["size"] = [2 * s for s in manifest["size"]]

    def scale(K: list[list[float]]) -> list[list[float]]:
        k = np.asarray(K, dtype=np.float64)
        # pixel centres at integers: new x = 2 x + 0.5
        return [[2 * k[0, 0], 2 * k[0, 1], 2 * k[0, 2] + 0.5], [0.0, 2 * k[1, 1], 2 * k[1, 2] + 0.5], [0, 0, 1.0]]

    for entry in manifest["scenes"] + manifest["items"]:
        entry["K"] = scale(entry["K"])
    (dst / "manifest.json").write_text(json.dumps(manifest))
    for png in dst.glob("scenes/*/*.png"):
        image = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(png), np.repeat(np.repeat(image, 2, axis=0), 2, axis=1))


def test_the_camera_size_path_is_scored_against_the_policy_size_render(tmp_path: Path) -> None:
    large = tmp_path / "mini-256"
    _doubled(MINI, large)
    small_set, large_set = ShiftSet(MINI, family="shift"), ShiftSet(large, family="shift")
    restorer = Restorer(MODELS / "r2c-fast-ref-libero.onnx", threads=1)
    fallback = Restorer(MODELS / "r2c-fast-mask-libero.onnx", threads=1)
    rows = run(small_set, large_set, restorer, fallback)
    assert len(rows) == len(small_set)
    # Area-averaging the doubled G0 gives the small G0 back: the resize puts every pixel where it belongs.
    assert all(r["g0_large"] == 100.0 for r in rows)
    for row in rows:
        assert all(np.isfinite(row[c]) for c in ("r2c_small", "r2c_large", "telea_small", "telea_large"))
    moved = [r for r in rows if r["displacement"] >= 0.3]
    # Either way the restorer beats Telea of the same size, and the doubled views are a fair copy of the small ones.
    assert np.mean([r["r2c_small"] - r["telea_small"] for r in moved]) > 0.5
    assert np.mean([r["r2c_large"] - r["telea_large"] for r in moved]) > 0.5
    assert abs(np.mean([r["telea_large"] - r["telea_small"] for r in moved])) < 2.0
    assert "R2C gain" in table(rows) and "| 0.3 |" in table(rows)


def test_sets_that_do_not_correspond_are_one_sentence(tmp_path: Path) -> None:
    with pytest.raises(R2CError, match="must be larger than"):
        main([str(MINI), str(MINI)])
    large = tmp_path / "mini-256"
    _doubled(MINI, large)
    manifest = json.loads((large / "manifest.json").read_text())
    shift = next(i for i in manifest["items"] if i["family"] == "shift")
    shift["T_dst_src"][0][3] += 0.05
    (large / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(R2CError, match=f"view {shift['scene']}/{shift['id']} has another camera"):
        main([str(MINI), str(large)])
    with pytest.raises(R2CError, match="does not exist"):
        main([str(MINI), str(large), "--model", str(tmp_path / "none.onnx")])
