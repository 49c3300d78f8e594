"""Choosing a reference frame: agreement score, picking, the reference file, and `r2c reference`."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from r2c.cli import main
from r2c.errors import R2CError
from r2c.evaluation.shiftset import ShiftSet
from r2c.runtime import Calibration, reproject
from r2c.runtime.reference import (
    ReferenceScorer,
    load_provenance,
    load_reference,
    pick_reference,
    pick_typical,
    reference_agreement,
    save_reference,
)

EPISODE_FRAMES = (0, 10, 20)


@pytest.fixture(scope="module")
def frames(example_dataset: Path) -> dict[tuple[int, int], np.ndarray]:
    """A few agentview frames of every libero-mini episode (one scene per episode), uint8 128x128x3."""
    from r2c.data.lerobot_source import open_source, read_frames

    source = open_source(None, example_dataset)
    camera = source.resolve_camera(None)
    out = {}
    for episode in source.episode_indices:
        for index, image in read_frames(source.episode_source(episode, camera), list(EPISODE_FRAMES), None):
            out[(episode, index)] = image
    return out


def holes(size: tuple[int, int]) -> np.ndarray:
    """A re-render's valid mask: an out-of-view band on the left and a disocclusion block are missing."""
    valid = np.ones(size, dtype=bool)
    valid[:, : size[1] // 4] = False
    valid[size[0] * 3 // 4 :, size[1] * 2 // 3 :] = False
    return valid


def rerender_of(image: np.ndarray, valid: np.ndarray) -> np.ndarray:
    out = image.copy()
    out[~valid] = 0
    return out


def one_sentence(err: pytest.ExceptionInfo[R2CError]) -> None:
    text = str(err.value)
    assert "\n" not in text and text.endswith("."), text


# ----- agreement and picking -----
def test_agreement_prefers_the_true_scene_and_tolerates_what_moved(frames) -> None:
    scene, other = frames[(0, 10)], frames[(1, 10)]
    valid = holes(scene.shape[:2])
    rerender = rerender_of(scene, valid)
    # 15 % of the view changed: the arm and an object elsewhere (here: pixels of another scene pasted in).
    moved = scene.copy()
    side = int(np.sqrt(0.15 * scene.shape[0] * scene.shape[1]))
    moved[30 : 30 + side, 40 : 40 + side] = other[30 : 30 + side, 40 : 40 + side]
    assert 0.13 < (moved != scene).any(axis=2).mean() <= 0.15

    assert reference_agreement(rerender, valid, scene) == 1.0  # the black holes are ignored, not compared
    moved_score = reference_agreement(rerender, valid, moved)
    other_score = reference_agreement(rerender, valid, other)
    assert moved_score > 0.8
    assert other_score < 0.5
    # Without the mask the black holes would count against the true scene.
    assert reference_agreement(rerender, None, scene) < 0.8


def test_pick_reference_picks_another_moment_of_the_same_scene(frames) -> None:
    valid = holes((128, 128))
    rerender = rerender_of(frames[(3, 10)], valid)
    candidates = [frames[(0, 0)], frames[(1, 20)], frames[(3, 20)], frames[(2, 0)], frames[(3, 0)]]
    choice = pick_reference(rerender, valid, candidates)
    assert choice.index in (2, 4)
    assert len(choice.scores) == len(candidates) and choice.score == max(choice.scores)
    # A generator is consumed once and gives the same answer.
    assert pick_reference(rerender, valid, (c for c in candidates)) == choice
    # Ties go to the lowest index.
    assert pick_reference(rerender, valid, [frames[(3, 10)], frames[(3, 10)]]).index == 0


def test_pick_reference_on_real_rerenders_prefers_the_own_scene(repo_root: Path) -> None:
    """Every shifted view of the bundled shift set, re-rendered: its scene's references (other initial states)
    beat the unrelated scene's reference."""
    shifts = ShiftSet(repo_root / "datasets" / "examples" / "shifts-mini")
    for item in shifts:
        r = reproject(item.shifted_rgb, item.depth, item.K_src, item.K_dst, item.T_dst_src, item.nominal_rgb.shape[:2])
        choice = pick_reference(r.image, r.valid, [item.unrelated_reference, *item.references])
        assert choice.index != 0, (item.scene, item.item, choice.scores)


def test_pick_typical_picks_the_common_workspace(frames) -> None:
    candidates = [frames[(1, 0)], frames[(0, 0)], frames[(0, 10)], frames[(0, 20)], frames[(3, 0)]]
    choice = pick_typical(candidates)
    assert choice.index in (1, 2, 3)
    assert choice.score == max(choice.scores) > 0.8


def test_scorer_refuses_bad_inputs(frames) -> None:
    image = frames[(0, 0)]
    valid = holes(image.shape[:2])
    bad = [
        lambda: reference_agreement(image.astype(np.float32), valid, image),
        lambda: reference_agreement(image[..., :1], valid, image),
        lambda: reference_agreement(image, valid.astype(np.uint8), image),
        lambda: reference_agreement(image, valid[:64], image),
        lambda: reference_agreement(image, valid, image[:64]),
        lambda: reference_agreement(image, np.zeros_like(valid), image),
        lambda: reference_agreement(image, valid, image, threshold=0.0),
        lambda: pick_reference(image, valid, []),
        lambda: pick_typical([]),
        lambda: pick_typical([image, image[:64]]),
    ]
    for call in bad:
        with pytest.raises(R2CError) as err:
            call()
        one_sentence(err)


def test_scorer_reduces_large_views_to_its_grid() -> None:
    def smooth(seed: int) -> np.ndarray:  # a workspace-like image: colour varies over tens of pixels
        small = np.random.default_rng(seed).integers(0, 256, (6, 8, 3), dtype=np.uint8)
        return cv2.resize(small, (300, 224), interpolation=cv2.INTER_LINEAR)

    view = smooth(0)
    scorer = ReferenceScorer(view)
    assert scorer.grid == (48, 64)
    assert scorer.score(view) == 1.0
    assert scorer.score(smooth(1)) < 0.2


# ----- the reference file -----
def test_save_and_load_round_trip(tmp_path: Path, frames) -> None:
    image = frames[(2, 10)]
    path = tmp_path / "refs" / "ref.png"
    sidecar = save_reference(path, image, {"dataset": "local/libero-mini", "episode": 2, "frame": 10, "score": 0.9})
    assert sidecar == tmp_path / "refs" / "ref.json"
    loaded = load_reference(path, size=(128, 128))
    assert loaded.dtype == np.uint8 and np.array_equal(loaded, image)
    record = json.loads(sidecar.read_text())
    assert record["episode"] == 2 and record["frame"] == 10 and record["size"] == [128, 128]
    assert load_provenance(path) == record
    # A PNG replaced behind the sidecar's back is detected.
    cv2.imwrite(str(path), np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(R2CError, match="does not belong") as err:
        load_provenance(path)
    one_sentence(err)


def test_reference_file_bad_inputs(tmp_path: Path, frames) -> None:
    image = frames[(0, 0)]
    save_reference(tmp_path / "ok.png", image, {})
    corrupt = tmp_path / "corrupt.png"
    corrupt.write_bytes(b"not a png at all")
    cases = [
        (lambda: load_reference(tmp_path / "missing.png"), "does not exist"),
        (lambda: load_reference(corrupt), "not a decodable image"),
        (lambda: load_reference(tmp_path), "is a folder"),
        (lambda: load_reference(tmp_path / "ok.png", size=(224, 224)), "is 128x128 but the re-render is 224x224"),
        (lambda: save_reference(tmp_path / "ref.jpg", image, {}), "must be a .png"),
        (lambda: save_reference(tmp_path / "g.png", image[..., 0], {}), "uint8"),
        (lambda: save_reference(tmp_path / "p.png", image, {"bad": object()}), "JSON"),
    ]
    for call, text in cases:
        with pytest.raises(R2CError, match=text) as err:
            call()
        one_sentence(err)
    assert not (tmp_path / "p.png").exists()  # refused before anything was written


# ----- the command -----
def run_cli(capsys, *args: str) -> tuple[int, str, str]:
    rc = main(["reference", *map(str, args)])
    captured = capsys.readouterr()
    return rc, captured.out, captured.err


def test_command_with_a_rerender_picks_the_live_frame(tmp_path: Path, capsys, example_dataset: Path, frames) -> None:
    live = frames[(2, 10)]
    valid = holes(live.shape[:2])
    cv2.imwrite(str(tmp_path / "rerender.png"), cv2.cvtColor(rerender_of(live, valid), cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(tmp_path / "valid.png"), valid.astype(np.uint8) * 255)
    out = tmp_path / "ref.png"
    rc, stdout, _ = run_cli(
        capsys, "--root", example_dataset, "--rerender", tmp_path / "rerender.png", "--valid", tmp_path / "valid.png",
        "--out", out, "--stride", 10,
    )  # fmt: skip
    assert rc == 0
    record = json.loads(out.with_suffix(".json").read_text())
    assert (record["mode"], record["episode"], record["frame"], record["score"]) == ("live-view", 2, 10, 1.0)
    assert record["candidates"] == 12 and record["camera"] == "observation.images.agentview"
    assert np.array_equal(load_reference(out), live)
    assert "episode 2 frame 10" in stdout and "score 1.000" in stdout


def test_command_with_rgbd_and_calibration(tmp_path: Path, capsys, example_dataset: Path) -> None:
    from r2c.data.lerobot_source import open_source, read_depth, read_frames, read_intrinsics

    source = open_source(None, example_dataset)
    episode = source.episode_source(1, source.resolve_camera(None), with_depth=True)
    _, rgb = next(read_frames(episode, [20], None))
    depth = read_depth(episode, [20], None)[0]
    k = read_intrinsics(episode, [20])[0]
    # The live camera sits a few centimetres from the training camera: make its RGB-D by re-rendering the
    # training frame into it; the command re-renders it back (the double reprojection's holes and resampling).
    t_live_train = np.eye(4)
    t_live_train[:3, 3] = (0.03, -0.02, 0.02)
    shifted = reproject(rgb, depth, k, k, t_live_train, rgb.shape[:2])
    cal = Calibration(k, k, np.linalg.inv(t_live_train), rgb.shape[:2])
    (tmp_path / "cal.json").write_text(json.dumps(cal.to_dict()))
    cv2.imwrite(str(tmp_path / "rgb.png"), cv2.cvtColor(shifted.image, cv2.COLOR_RGB2BGR))
    np.save(tmp_path / "depth.npy", shifted.depth)
    cv2.imwrite(str(tmp_path / "depth.png"), np.round(shifted.depth * 1000).astype(np.uint16))
    for depth_file in ("depth.npy", "depth.png"):
        out = tmp_path / f"ref-{depth_file}.png"
        rc, stdout, _ = run_cli(
            capsys, "--root", example_dataset, "--rgb", tmp_path / "rgb.png", "--depth", tmp_path / depth_file,
            "--calibration", tmp_path / "cal.json", "--out", out, "--stride", 10,
        )  # fmt: skip
        assert rc == 0, stdout
        record = json.loads(out.with_suffix(".json").read_text())
        assert (record["episode"], record["frame"]) == (1, 20) and record["score"] > 0.9, record


def test_command_without_a_live_view_picks_the_typical_frame(tmp_path: Path, capsys, example_dataset: Path) -> None:
    out = tmp_path / "ref.png"
    rc, stdout, _ = run_cli(capsys, "--root", example_dataset, "--out", out, "--stride", 10, "--size", 64, 80)
    assert rc == 0
    assert "no live view given" in stdout and "median" in stdout
    record = json.loads(out.with_suffix(".json").read_text())
    assert record["mode"] == "typical" and record["size"] == [64, 80]
    assert load_reference(out, size=(64, 80)).shape == (64, 80, 3)


def test_command_refuses_bad_input(tmp_path: Path, capsys, example_dataset: Path) -> None:
    image = np.full((128, 128, 3), 90, np.uint8)
    cv2.imwrite(str(tmp_path / "img.png"), image)
    cv2.imwrite(str(tmp_path / "mask.png"), np.full((128, 128), 255, np.uint8))
    cv2.imwrite(str(tmp_path / "small.png"), np.full((64, 64), 255, np.uint8))
    cv2.imwrite(str(tmp_path / "depth8.png"), np.full((128, 128), 9, np.uint8))
    cv2.imwrite(str(tmp_path / "empty.png"), np.zeros((128, 128), np.uint8))
    ds, img, mask, out = example_dataset, tmp_path / "img.png", tmp_path / "mask.png", tmp_path / "r.png"
    cases = [
        (["--root", ds, "--rerender", img, "--out", out], "go together"),
        (["--root", ds, "--rerender", img, "--valid", mask, "--rgb", img, "--out", out], "not both"),
        (["--root", ds, "--rgb", img, "--depth", tmp_path / "depth8.png", "--out", out], "--calibration"),
        (["--root", ds, "--rerender", img, "--valid", tmp_path / "small.png", "--out", out], "64x64"),
        (["--root", ds, "--rerender", img, "--valid", tmp_path / "empty.png", "--out", out], "too few valid"),
        (["--root", ds, "--rerender", img, "--valid", mask, "--size", 64, 64, "--out", out], "--size 64 64"),
        (["--root", ds, "--rerender", tmp_path / "nope.png", "--valid", mask, "--out", out], "does not exist"),
        (["--root", ds, "--rgb", img, "--depth", img, "--calibration", tmp_path / "c", "--out", out], "calibration"),
        (["--root", ds, "--out", tmp_path / "r.jpg"], "must name a .png"),
        (["--root", ds, "--out", out, "--stride", 0], "--stride"),
        (["--root", tmp_path / "no-dataset", "--out", out], "does not exist"),
        (["--out", out], "--root"),
    ]
    for args, text in cases:
        rc, _, err = run_cli(capsys, *args)
        assert rc == 2, (args, err)
        line = err.strip()
        assert line.startswith("r2c: error:") and text in line and "\n" not in line, (args, line)
    assert not out.exists()


def test_command_refuses_a_depth_file_of_the_wrong_kind(tmp_path: Path, capsys, example_dataset: Path) -> None:
    k = np.array([[100.0, 0, 63.5], [0, 100.0, 63.5], [0, 0, 1]])
    (tmp_path / "cal.json").write_text(json.dumps(Calibration(k, k, np.eye(4), (128, 128)).to_dict()))
    cv2.imwrite(str(tmp_path / "rgb.png"), np.zeros((128, 128, 3), np.uint8))
    cv2.imwrite(str(tmp_path / "depth8.png"), np.full((128, 128), 9, np.uint8))
    np.save(tmp_path / "depth3.npy", np.ones((128, 128, 3), np.float32))
    for name in ("depth8.png", "depth3.npy"):
        rc, _, err = run_cli(
            capsys, "--root", example_dataset, "--rgb", tmp_path / "rgb.png", "--depth", tmp_path / name,
            "--calibration", tmp_path / "cal.json", "--out", tmp_path / "r.png",
        )  # fmt: skip
        assert rc == 2 and "--depth" in err and "\n" not in err.strip(), err
