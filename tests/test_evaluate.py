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
    assert main(["eval", str(SHIFTS), "--keep-valid-below", "1.5"]) == 2
    assert "share of pixels in [0, 1]" in capsys.readouterr().err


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
    # --keep-valid-below 0: the model's own output, not the re-render's valid pixels put back after small moves.
    code = main(["eval", str(SHIFTS), "--model", str(model), "--family", "shift", "--displacements", "0.0", "0.1",
                 "--keep-valid-below", "0", "--out", str(out)])
    assert code == 0
    rows = {(r["displacement"], r["method"]): r for r in _summary(out)}
    # The bar for an unshifted view: the restorer must leave it intact (>= 35 dB).
    assert float(rows[("0.0", "r2c")]["psnr"]) >= 35.0
    # On a real 0.1 m shift the model must fill the re-render's holes far better than leaving them black.
    assert float(rows[("0.1", "r2c")]["psnr_missing"]) > float(rows[("0.1", "rerender")]["psnr_missing"]) + 8


# ----------------------------------------------------------------------------------------------------------------
# References and ref-fill, on tiny synthetic shift sets (no simulator)
# ----------------------------------------------------------------------------------------------------------------
def _write_synthetic_set(
    root: Path, scenes: list[tuple[str, int, int]], size: tuple[int, int] = (24, 32), references: int = 2
) -> Path:
    """A shift set of a flat wall 1 m in front of the nominal camera; per scene an unshifted view and one moved
    0.1 m sideways (its re-render misses a strip at one border). Reference k of scene i is a flat colour
    (10 i + k + 1) in every channel, so a test can tell whose reference a method used. ``references=0``
    writes the manifest as sets made before references existed (no ``references`` key)."""
    import json

    from r2c.data.pair_store import encode_png
    from r2c.libero.shifts import encode_depth_png

    h, w = size
    K = [[30.0, 0.0, (w - 1) / 2], [0.0, 30.0, (h - 1) / 2], [0.0, 0.0, 1.0]]
    rng = np.random.default_rng(0)
    depth = encode_depth_png(np.ones((h, w), np.float32))
    manifest: dict = {"format": "r2c-shiftset", "version": 1, "size": [h, w], "scenes": [], "items": []}
    for i, (suite, task, state) in enumerate(scenes):
        scene_id = f"{suite}_t{task:02d}_s{state:02d}"
        folder = root / "scenes" / scene_id
        folder.mkdir(parents=True)
        nominal = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        (folder / "nominal_rgb.png").write_bytes(encode_png(nominal))
        (folder / "nominal_depth.png").write_bytes(depth)
        scene = {"id": scene_id, "suite": suite, "task_index": task, "init_state": state, "K": K,
                 "T_world_cam": np.eye(4).tolist()}
        if references:
            scene["references"] = []
            for k in range(references):
                name = f"reference_{k}_rgb.png"
                (folder / name).write_bytes(encode_png(np.full((h, w, 3), 10 * i + k + 1, np.uint8)))
                scene["references"].append({"file": name, "init_state": k, "seed": k})
        manifest["scenes"].append(scene)
        for d in (0.0, 0.1):
            T = np.eye(4)
            T[0, 3] = d
            item = f"shift_{d:.1f}m_p0"
            (folder / f"{item}_rgb.png").write_bytes(encode_png(nominal))
            (folder / f"{item}_depth.png").write_bytes(depth)
            manifest["items"].append({"scene": scene_id, "id": item, "family": "shift", "displacement": d,
                                      "params": {}, "K": K, "T_world_cam": T.tolist(), "T_dst_src": T.tolist()})
    (root / "manifest.json").write_text(json.dumps(manifest))
    return root


class _FakeRestorer:
    """Stands in for r2c.runtime.Restorer: records what each call was given and returns the image unchanged."""

    def __init__(self, inputs: tuple[str, ...] | None) -> None:
        if inputs is not None:
            self.inputs = inputs
        self.calls: list[dict] = []

    def restore(self, image: np.ndarray, **kwargs) -> np.ndarray:
        self.calls.append(kwargs)
        return image.copy()


TWO_TASKS = [("libero_goal", 1, 40), ("libero_goal", 1, 41), ("libero_10", 3, 40)]


def test_ref_fill_copies_the_reference_into_holes_only(tmp_path: Path) -> None:
    from r2c.evaluation.evaluate import ref_fill
    from r2c.evaluation.shiftset import ShiftSet
    from r2c.runtime.reproject import reproject

    view = ShiftSet(_write_synthetic_set(tmp_path / "set", TWO_TASKS), displacements=[0.1])[0]
    r = reproject(view.shifted_rgb, view.depth, view.K_src, view.K_dst, view.T_dst_src, view.nominal_rgb.shape[:2])
    missing = ~r.valid
    assert 0.05 < missing.mean() < 0.5  # a 0.1 m sideways move at f = 30 px leaves a 3-pixel strip
    filled = ref_fill(r.image, missing, view.references[0])
    assert np.array_equal(filled[missing], view.references[0][missing])
    assert np.array_equal(filled[~missing], r.image[~missing])
    with pytest.raises(ValueError):
        ref_fill(r.image, missing, view.references[0][:-1])


def test_ref_fill_shaded_takes_the_models_non_learned_steps() -> None:
    from r2c.evaluation.evaluate import ref_fill_shaded
    from r2c.runtime.inpaint import telea
    from r2c.runtime.shading import DEFAULT_SHADING

    rng = np.random.default_rng(0)
    base = rng.integers(60, 200, (48, 64, 3)).astype(np.uint8)
    valid = np.ones((48, 64), bool)
    valid[10:20, 30:40] = False
    # The re-render is the reference under a dimmer light: shading must lift its valid pixels toward it.
    image = (base.astype(np.float32) * 0.7).astype(np.uint8)
    image[~valid] = 0
    out = ref_fill_shaded(image, valid, base, min_agreement=0.0, shading=DEFAULT_SHADING)
    assert np.array_equal(out[~valid], base[~valid])  # the holes come from the reference
    before = np.abs(image[valid].astype(int) - base[valid]).mean()
    after = np.abs(out[valid].astype(int) - base[valid]).mean()
    assert after < 0.5 * before
    plain = ref_fill_shaded(image, valid, base, min_agreement=0.0, shading=None)
    assert np.array_equal(plain[valid], image[valid])
    # A reference of another scene fails the gate: no copying, the holes go to Telea.
    other = rng.integers(0, 255, (48, 64, 3)).astype(np.uint8)
    refused = ref_fill_shaded(image, valid, other, min_agreement=0.9)
    assert np.array_equal(refused, telea(image, ~valid))


def test_set_without_references_still_loads_and_evaluates(tmp_path: Path) -> None:
    from r2c.evaluation.evaluate import evaluate
    from r2c.evaluation.shiftset import ShiftSet

    shiftset = ShiftSet(_write_synthetic_set(tmp_path / "old", TWO_TASKS, references=0))
    assert not shiftset.has_references
    item = shiftset[1]
    assert item.references == [] and item.unrelated_reference is None
    model = _FakeRestorer(("image", "valid", "reference"))
    rows = evaluate(shiftset, model, tmp_path / "out")
    # No references: no ref-fill, and a reference-guided model runs without one only.
    assert {r.method for r in rows} == {"raw", "rerender", "telea", "r2c-noref"}
    assert all(call["reference"] is None for call in model.calls)


def test_unrelated_reference_comes_from_another_task(tmp_path: Path) -> None:
    from r2c.evaluation.shiftset import ShiftSet

    shiftset = ShiftSet(_write_synthetic_set(tmp_path / "set", TWO_TASKS))
    assert shiftset.has_references
    firsts = {item.scene: (item.references, item.unrelated_reference) for item in shiftset}
    refs, unrelated = firsts["libero_goal_t01_s40"]
    assert [int(r[0, 0, 0]) for r in refs] == [1, 2] and refs[0].shape == (24, 32, 3) and refs[0].dtype == np.uint8
    # The next scene of the same task (state 41) is skipped: the unrelated one is libero_10's (scene 2).
    assert int(unrelated[0, 0, 0]) == 21
    assert int(firsts["libero_goal_t01_s41"][1][0, 0, 0]) == 21
    assert int(firsts["libero_10_t03_s40"][1][0, 0, 0]) == 1  # wraps around to the first scene
    one_task = ShiftSet(_write_synthetic_set(tmp_path / "one", TWO_TASKS[:2]))
    assert all(item.unrelated_reference is None and len(item.references) == 2 for item in one_task)


def test_reference_model_runs_three_ways_and_reports_every_method(tmp_path: Path) -> None:
    from r2c.evaluation.evaluate import METHODS, evaluate, markdown_table, write_reports
    from r2c.evaluation.shiftset import ShiftSet

    shiftset = ShiftSet(_write_synthetic_set(tmp_path / "set", TWO_TASKS))
    model = _FakeRestorer(("image", "valid", "reference"))
    # The synthetic references are flat colours that fit no view: the pipeline's agreement gate drops them ...
    gated = _FakeRestorer(("image", "valid", "reference"))
    evaluate(shiftset, gated, tmp_path / "gated")
    assert all(c["reference"] is None for c in gated.calls)
    # ... so the plumbing of the three ways is checked with the gate off.
    rows = evaluate(shiftset, model, tmp_path / "out", min_reference_agreement=0.0)
    assert [r.method for r in rows[: len(METHODS)]] == list(METHODS)
    first = model.calls[:3]  # the first view (scene 0): its own reference, libero_10's, none
    assert [None if c["reference"] is None else int(c["reference"][0, 0, 0]) for c in first] == [1, 21, None]
    assert all(c["valid"].dtype == bool and c["valid"].all() for c in first)  # the unshifted view misses nothing
    assert not model.calls[3]["valid"].all()  # the 0.1 m view has holes, and the model is told where
    summary = write_reports(rows, tmp_path / "out")
    assert {e["method"] for e in summary} == set(METHODS)
    header = markdown_table(summary).splitlines()[2]
    for method in METHODS:
        assert f"{method} PSNR / SSIM" in header
    with (tmp_path / "out" / "summary.csv").open() as handle:
        assert {r["method"] for r in csv.DictReader(handle)} == set(METHODS)
    # An image-only model (also one without `inputs`, from before the reference inputs) gives just r2c.
    for image_only in (_FakeRestorer(None), _FakeRestorer(("image",))):
        methods = {r.method for r in evaluate(shiftset, image_only, tmp_path / "out2")}
        assert methods == {"raw", "rerender", "telea", "ref-fill", "ref-fill-shaded", "r2c"}
        assert image_only.calls == [{}] * len(shiftset)


def test_eval_at_224_with_references_through_the_command(tmp_path: Path, capsys) -> None:
    shiftset = _write_synthetic_set(tmp_path / "set", TWO_TASKS[1:], size=(224, 224))
    out = tmp_path / "eval"
    assert main(["eval", str(shiftset), "--out", str(out)]) == 0
    rows = {(r["displacement"], r["method"]): r for r in _summary(out)}
    assert float(rows[("0.1", "ref-fill")]["missing_fraction"]) > 0.01
    # The references are flat grey and the holes random texture: ref-fill differs from Telea on the holes only.
    assert rows[("0.1", "ref-fill")]["psnr_missing"] != rows[("0.1", "telea")]["psnr_missing"]
    assert float(rows[("0.0", "ref-fill")]["psnr"]) == PSNR_CAP_DB
    assert "ref-fill PSNR / SSIM" in capsys.readouterr().out


def test_ref_fill_on_the_bundled_set_beats_telea_on_large_shifts(tmp_path: Path) -> None:
    out = tmp_path / "eval"
    assert main(["eval", str(SHIFTS), "--family", "shift", "--displacements", "0.5", "--out", str(out)]) == 0
    rows = {r["method"]: r for r in _summary(out)}
    # Copying a reference of the same scene into the holes beats inpainting them (measured +3.7 dB on the holes).
    assert float(rows["ref-fill"]["psnr_missing"]) > float(rows["telea"]["psnr_missing"]) + 1.0
    assert float(rows["ref-fill"]["psnr"]) > float(rows["telea"]["psnr"])


SHIPPED = [
    "r2c-fast-libero", "r2c-fast-mask-libero", "r2c-fast-ref-libero", "r2c-fast4-ref-libero", "r2c-fast4s-ref-libero"
]  # fmt: skip


@pytest.mark.parametrize("name", SHIPPED)
def test_each_shipped_model_beats_telea_on_the_bundled_set(tmp_path: Path, name: str) -> None:
    # The bar a shipped model must clear: on every shifted view of the bundled set taken together, restoring the
    # re-render beats the classical pipeline (re-render + Telea) on PSNR. A reference-guided model is scored with
    # the scene's own reference (method r2c) and must also beat copying that reference into the holes.
    model = SHIFTS.parents[1].parent / "export" / f"{name}.onnx"
    out = tmp_path / "eval"
    code = main(["eval", str(SHIFTS), "--model", str(model), "--family", "shift", "--displacements", "0.1", "0.3",
                 "0.5", "0.9", "--out", str(out)])  # fmt: skip
    assert code == 0
    with (out / "views.csv").open() as handle:
        views = list(csv.DictReader(handle))
    psnr = {m: np.mean([float(v["psnr"]) for v in views if v["method"] == m]) for m in ("telea", "ref-fill", "r2c")}
    assert psnr["r2c"] > psnr["telea"]
    if name.endswith("-ref-libero"):
        assert psnr["r2c"] > psnr["ref-fill"]
