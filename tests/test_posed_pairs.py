"""Posed-view pairs (`r2c build-pairs --shift-set DIR` / `--sweep`), mixing them into training by a share, the
visibility check of geometric demo pairs, and references drawn from training episodes only."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import ClassVar

import cv2
import numpy as np
import pytest

from r2c.data.build_pairs_cli import main as build_main
from r2c.data.pair_store import PairStore, encode_png
from r2c.errors import R2CError

REPO = Path(__file__).resolve().parents[1]
SIZE = (24, 32)


def _k(size: tuple[int, int] = SIZE, f: float = 30.0) -> np.ndarray:
    h, w = size
    return np.array([[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]])


def _scene(size: tuple[int, int], seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A textured wall 1.2 m away with a box 0.4 m nearer: uint8 (H, W, 3) RGB and float32 (H, W) depth."""
    h, w = size
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    depth = np.full((h, w), 1.2, np.float32)
    depth[h // 3 : 2 * h // 3, w // 3 : w // 2] = 0.8
    return rgb, depth


def write_shift_set(root: Path, scenes: list[tuple[str, int, int]], size: tuple[int, int] = SIZE) -> Path:
    """A shift set (format r2c-shiftset 1) of wall-and-box scenes: per scene a nominal view and three views moved
    0.05-0.15 m sideways (the shifted RGB is the nominal texture; what matters is the geometry), and two
    reference frames of flat colour 10 i + k + 1 (scene i, reference k) at initial states k and 50 + k."""
    from r2c.libero.shifts import encode_depth_png

    K = _k(size).tolist()
    manifest: dict = {"format": "r2c-shiftset", "version": 1, "size": list(size), "scenes": [], "items": []}
    for i, (suite, task, state) in enumerate(scenes):
        scene_id = f"{suite}_t{task:02d}_s{state:02d}"
        folder = root / "scenes" / scene_id
        folder.mkdir(parents=True)
        rgb, depth = _scene(size, i)
        (folder / "nominal_rgb.png").write_bytes(encode_png(rgb))
        (folder / "nominal_depth.png").write_bytes(encode_depth_png(depth))
        refs = []
        for k, ref_state in enumerate((state - 1, 50 + i)):
            name = f"reference_{k}_rgb.png"
            (folder / name).write_bytes(encode_png(np.full((*size, 3), 10 * i + k + 1, np.uint8)))
            refs.append({"file": name, "init_state": ref_state, "seed": k})
        manifest["scenes"].append({"id": scene_id, "suite": suite, "task_index": task, "init_state": state, "K": K,
                                   "T_world_cam": np.eye(4).tolist(), "references": refs})
        for d in (0.05, 0.1, 0.15):
            T = np.eye(4)
            T[0, 3] = d
            item = f"shift_{d:.2f}m_p0"
            (folder / f"{item}_rgb.png").write_bytes(encode_png(rgb))
            (folder / f"{item}_depth.png").write_bytes(encode_depth_png(depth))
            manifest["items"].append({"scene": scene_id, "id": item, "family": "shift", "displacement": d,
                                      "params": {}, "K": K, "T_world_cam": T.tolist(), "T_dst_src": T.tolist()})
    (root / "manifest.json").write_text(json.dumps(manifest))
    return root


SCENES = [("libero_goal", 1, 21), ("libero_goal", 1, 22), ("libero_object", 3, 23), ("libero_object", 3, 24)]


def build(args: list[str]) -> int:
    return build_main([*args])


def files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def shift_set(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_shift_set(tmp_path_factory.mktemp("set") / "shifts", SCENES)


def test_shift_set_pairs_are_the_pipelines_own_rerender(shift_set: Path, tmp_path: Path) -> None:
    from r2c.evaluation.shiftset import ShiftSet
    from r2c.runtime import Calibration, RestorePipeline

    out = tmp_path / "pairs"
    assert build(["--shift-set", str(shift_set), "--out", str(out), "--val-fraction", "0.5", "--seed", "3"]) == 0
    store = PairStore(out)
    shifts = ShiftSet(shift_set)
    assert len(store) == len(shifts) == 12
    # RestorePipeline with its defaults, as a robot runs it (the restorer is never called by rerender).
    model = REPO / "export" / "r2c-fast-mask-libero.onnx"
    scene_order = [s["id"] for s in shifts.manifest["scenes"]]
    pipeline = RestorePipeline(model, Calibration(np.eye(3), np.eye(3), np.eye(4), SIZE))
    for pair in store:
        meta = pair["meta"]
        view = next(v for v in shifts if v.scene == meta["scene"] and v.item == meta["view"])
        assert meta["episode_index"] == scene_order.index(view.scene)
        pipeline.set_calibration(Calibration(view.K_src, view.K_dst, view.T_dst_src, SIZE))
        expected = pipeline.rerender(view.shifted_rgb, view.depth)
        np.testing.assert_array_equal(pair["input"], expected.image)
        np.testing.assert_array_equal(pair["mask"], ~expected.valid)
        np.testing.assert_array_equal(pair["target"], view.nominal_rgb)
        assert pair["mask"].any() and not pair["mask"].all()  # a real move leaves holes, not a blank view
        assert meta["degradation"] == "posed-view" and meta["rerender"]["visibility_check"] is True
        assert meta["shift_m"] == pytest.approx(view.displacement, abs=1e-6)
        for key in ("split", "episode_index", "frame_index", "seed", "repo_id", "camera", "missing_fraction"):
            assert key in meta
        ref = meta["reference"]
        if ref["kind"] == "none":
            assert pair["reference"] is None
        else:
            assert pair["reference"] is not None and pair["reference"].shape == (*SIZE, 3)
    # Whole scenes per split, and no pair sees a reference from a val scene (or its initial state).
    splits = {m["episode_index"]: m["split"] for m in store.metas}
    val_scenes = {scene_order[e] for e, s in splits.items() if s == "val"}
    assert 0 < len(val_scenes) < len(SCENES)
    val_states = {(s["suite"], s["task_index"], s["init_state"]) for s in shifts.manifest["scenes"]
                  if s["id"] in val_scenes}
    for meta in store.metas:
        ref = meta["reference"]
        if meta["split"] == "train" and ref["kind"] != "none":
            scene = shifts.scenes[ref["scene"]]
            assert ref["kind"] == "unrelated" or ref["scene"] == meta["scene"]
            if ref["kind"] == "unrelated":
                assert ref["scene"] not in val_scenes
            state = scene["references"][ref["index"]]["init_state"]
            assert (scene["suite"], scene["task_index"], state) not in val_states


def test_shift_set_build_is_deterministic_and_resumable(shift_set: Path, tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    args = ["--shift-set", str(shift_set), "--val-fraction", "0.25", "--seed", "7"]
    assert build([*args, "--out", str(a)]) == 0
    assert build([*args, "--out", str(b)]) == 0
    assert files(a) == files(b)
    # A killed run: one shard without its completion marker, no manifest. The rerun rebuilds it, byte for byte.
    (b / "manifest.json").unlink()
    (b / "shards" / "episode_000001" / "pairs.json").unlink()
    (b / "shards" / "episode_000001" / "000000.input.png").write_bytes(b"partial")
    assert build([*args, "--out", str(b)]) == 0
    assert files(a) == files(b)
    # Another seed into the same store is refused; into a new one it draws other references.
    with pytest.raises(R2CError, match="different arguments"):
        build(["--shift-set", str(shift_set), "--val-fraction", "0.25", "--seed", "8", "--out", str(b)])
    c = tmp_path / "c"
    assert build(["--shift-set", str(shift_set), "--val-fraction", "0.25", "--seed", "8", "--out", str(c)]) == 0
    assert [m["reference"] for m in PairStore(a).metas] != [m["reference"] for m in PairStore(c).metas]


def test_shift_set_bad_input(shift_set: Path, tmp_path: Path) -> None:
    import shutil

    with pytest.raises(R2CError, match="does not exist"):
        build(["--shift-set", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o1")])
    no_depth = tmp_path / "no-depth"
    shutil.copytree(shift_set, no_depth)
    next((no_depth / "scenes").glob("*/shift_0.10m_p0_depth.png")).unlink()
    with pytest.raises(R2CError, match="has no depth for view"):
        build(["--shift-set", str(no_depth), "--out", str(tmp_path / "o2")])
    blank = tmp_path / "blank-depth"
    shutil.copytree(shift_set, blank)
    for path in (blank / "scenes").glob("*/shift_*_depth.png"):
        cv2.imwrite(str(path), np.zeros(SIZE, np.uint16))  # no valid pixel (what NaN-only depth is stored as)
    with pytest.raises(R2CError, match="has no valid depth"):
        build(["--shift-set", str(blank), "--out", str(tmp_path / "o3")])
    assert not (tmp_path / "o3" / "manifest.json").exists()
    with pytest.raises(R2CError, match="--camera does not apply"):
        build(["--shift-set", str(shift_set), "--camera", "observation.images.side", "--out", str(tmp_path / "o4")])
    # The console script: one sentence on stderr, exit status 2.
    done = subprocess.run([sys.executable, "-m", "r2c.cli", "build-pairs", "--shift-set", str(tmp_path / "nowhere"),
                           "--out", str(tmp_path / "o5")], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip().count("\n") == 0 and "does not exist" in done.stderr


# Sweeps (LeRobot datasets of a moving RGB-D camera) -----------------------------------------------------------
SWEEP_SIZE = (32, 40)
SWEEP_CAMERA = "observation.images.front"
SWEEP_F = 60.0  # focal length, pixels: a 4 cm step is 2.4 pixels at the wall
SWEEP_STEP = 0.04  # metres the camera slides per frame


def _wall_view(t: float, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """What a camera at x = t metres sees of a static textured wall 1 m in front of it: RGB and depth."""
    h, w = size
    K = _k(size, SWEEP_F)
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    x = (u - K[0, 2]) / K[0, 0] + t
    y = (v - K[1, 2]) / K[1, 1]
    wave = 0.5 + 0.5 * np.sin(x / 0.05)  # a 0.3 m period: ~19 pixels
    rgb = np.stack([40 + 180 * wave, 90 + 60 * (y > 0), 200 - 150 * wave], -1)
    return rgb.astype(np.uint8), np.full((h, w), 1.0, np.float32)


def make_sweep(root: Path, episodes: int = 2, frames: int = 8, poses: bool = True, nan_frames: tuple = ()) -> Path:
    """A LeRobot v3 dataset of a camera sliding 4 cm a frame along a static wall, with per-frame depth,
    intrinsics and (``poses``) row-major T_world_cam; ``nan_frames``: frames whose pose the tracker lost (NaN)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    h, w = SWEEP_SIZE
    names = ["height", "width", "channels"]
    features = {
        SWEEP_CAMERA: {"dtype": "video", "shape": (h, w, 3), "names": names},
        "observation.depth.front": {"dtype": "video", "shape": (h, w, 1), "names": names,
                                    "info": {"is_depth_map": True}},
        "observation.camera.front.intrinsics": {"dtype": "float32", "shape": (9,), "names": None},
        "observation.state": {"dtype": "float32", "shape": (2,), "names": ["x", "y"]},
        "action": {"dtype": "float32", "shape": (2,), "names": ["x", "y"]},
    }
    if poses:
        features["observation.camera.front.pose"] = {"dtype": "float32", "shape": (16,), "names": None}
    ds = LeRobotDataset.create("local/sweep", fps=10, features=features, root=root, use_videos=True)
    for episode in range(episodes):
        for frame in range(frames):
            t = SWEEP_STEP * frame + 0.005 * episode
            rgb, depth = _wall_view(t, SWEEP_SIZE)
            pose = np.eye(4, dtype=np.float32)
            pose[0, 3] = t
            if frame in nan_frames:
                pose[:] = np.nan
            item = {SWEEP_CAMERA: rgb, "observation.depth.front": depth[..., None],
                    "observation.camera.front.intrinsics": _k(SWEEP_SIZE, SWEEP_F).astype(np.float32).reshape(9),
                    "observation.state": np.zeros(2, np.float32), "action": np.zeros(2, np.float32),
                    "task": "sweep of the workspace"}
            if poses:
                item["observation.camera.front.pose"] = pose.reshape(16)
            ds.add_frame(item)
        ds.save_episode(parallel_encoding=False)
    ds.finalize()
    return root


@pytest.fixture(scope="module")
def sweep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_sweep(tmp_path_factory.mktemp("sweep") / "ds", episodes=3, nan_frames=(3,))


def test_sweep_pairs(sweep: Path, tmp_path: Path) -> None:
    from r2c.data.posed_build import source_frame

    out = tmp_path / "pairs"
    args = ["--root", str(sweep), "--sweep", "--frame-gap", "1", "3", "--val-fraction", "0.34", "--seed", "1"]
    assert build([*args, "--out", str(out)]) == 0
    store = PairStore(out)
    metas = store.metas
    # Frame 3 has no pose: never a target, never a source; 7 targets per episode.
    assert len(store) == 21
    assert all(3 not in (m["frame_index"], m["source_frame_index"]) for m in metas)
    for pair in store:
        meta = pair["meta"]
        gap = meta["source_frame_index"] - meta["frame_index"]
        assert gap != 0 and abs(gap) <= 4
        assert meta["shift_m"] == pytest.approx(SWEEP_STEP * abs(gap), abs=1e-4)
        assert meta["depth_cleaning"] is True and meta["source"] == "sweep"
        # The re-render of the wall agrees with the true view where valid (video compression aside), far better
        # than the source frame itself, and the strip the source camera did not see is missing on the side the
        # camera moved away from.
        valid = ~pair["mask"]
        assert valid.mean() > 0.6
        err = np.abs(pair["input"].astype(int) - pair["target"].astype(int))[valid].mean()
        t_src = SWEEP_STEP * meta["source_frame_index"] + 0.005 * meta["episode_index"]
        unmoved = np.abs(_wall_view(t_src, SWEEP_SIZE)[0].astype(int) - pair["target"].astype(int))[valid].mean()
        assert err < 0.5 * unmoved
        side = pair["mask"][:, :2] if gap > 0 else pair["mask"][:, -2:]
        assert side.mean() > 0.5
        ref = meta["reference"]
        if meta["split"] == "train" and ref.get("episode_index") is not None:
            assert ref["episode_index"] != meta["episode_index"]
            assert metas[[m["episode_index"] for m in metas].index(ref["episode_index"])]["split"] == "train"
        if ref["kind"] == "same-scene":
            assert pair["reference"] is not None
            assert ref["pose_offset"][0] <= 0.05 and ref["pose_offset"][1] <= 5.0
    assert source_frame(1, 0, 0, 8, (1, 3), {0, 1, 2, 4}) in (1, 2, 4)
    again = tmp_path / "again"
    assert build([*args, "--out", str(again)]) == 0
    assert files(out) == files(again)


def test_sweep_bad_input(sweep: Path, tmp_path: Path) -> None:
    with pytest.raises(R2CError, match="does not exist"):
        build(["--root", str(tmp_path / "nowhere"), "--sweep", "--out", str(tmp_path / "o1")])
    with pytest.raises(R2CError, match="not a colour camera"):
        build(["--root", str(sweep), "--sweep", "--camera", "observation.images.top", "--out", str(tmp_path / "o2")])
    unposed = make_sweep(tmp_path / "unposed", episodes=1, frames=3, poses=False)
    with pytest.raises(R2CError, match=r"no poses \(observation.camera.front.pose"):
        build(["--root", str(unposed), "--sweep", "--out", str(tmp_path / "o3")])
    with pytest.raises(R2CError, match="--frame-gap"):
        build(["--root", str(sweep), "--sweep", "--frame-gap", "3", "1", "--out", str(tmp_path / "o4")])


# Mixing by a share ---------------------------------------------------------------------------------------------
class _Split(list):
    """A split stand-in: a list of pairs with a manifest."""

    manifest: ClassVar[dict] = {}


def test_share_mix_draws_the_share() -> None:
    from r2c.data.datamodule import ShareMix

    primary, secondary = _Split(f"p{i}" for i in range(30)), _Split(f"s{i}" for i in range(4))
    mix = ShareMix(primary, secondary, 0.25)
    items = [mix[i] for i in range(len(mix))]
    assert len(mix) == 40 and items[:30] == list(primary)
    assert items[30:] == [f"s{i % 4}" for i in range(10)]  # repeated in turn
    few = ShareMix(_Split(f"p{i}" for i in range(4)), _Split(f"s{i}" for i in range(10)), 0.5)
    assert [few[i] for i in range(4, 8)] == ["s0", "s2", "s5", "s7"]  # evenly spread
    assert [ShareMix(primary, secondary, 1.0)[i] for i in range(4)] == list(secondary)
    assert len(ShareMix(primary, secondary, 0.0)) == 30


def test_datamodule_mixes_posed_pairs(shift_set: Path, tmp_path: Path) -> None:
    from r2c.data.datamodule import R2CDataModule, ShareMix

    posed = tmp_path / "posed"
    assert build(["--shift-set", str(shift_set), "--out", str(posed), "--val-fraction", "0.25"]) == 0
    other = tmp_path / "posed2"
    assert build(["--shift-set", str(shift_set), "--out", str(other), "--val-fraction", "0.25", "--seed", "1"]) == 0
    dm = R2CDataModule(root=str(posed), mix_root=str(other), mix_share=0.5, crop_size=16, num_workers=0)
    dm.check()
    assert dm.train_set is not None and isinstance(dm.train_set.store, ShareMix)
    n_train = sum(m["split"] == "train" for m in PairStore(posed).metas)
    assert len(dm.train_set) == 2 * n_train
    assert dm.train_set[len(dm.train_set) - 1]["input"].shape == (3, 16, 16)
    assert len(R2CDataModule(root=str(posed), crop_size=16, num_workers=0).hparams) > 0  # default: no mixing
    with pytest.raises(R2CError, match=r"needs data\.mix_root"):
        R2CDataModule(root=str(posed), mix_share=0.3)
    with pytest.raises(R2CError, match=r"in \[0, 1\]"):
        R2CDataModule(root=str(posed), mix_root=str(other), mix_share=1.5)


# Demo-frame pairs: the visibility check and the reference pool -------------------------------------------------
def test_geometric_visibility_check_is_opt_in() -> None:
    from r2c.data.degrade import pair_rng
    from r2c.data.degrade_geometric import GeometricConfig, config_record, degrade_geometric

    size = (48, 64)
    rgb, depth = _scene(size, 0)
    depth[:, : size[1] // 4] = 0.7  # a near slab: what a virtual camera sees behind it is unknown
    k = _k(size, 50.0)
    extra = 0
    for frame in range(4):
        plain = degrade_geometric(rgb, depth, k, pair_rng(0, 0, frame), (1.0, 1.0), GeometricConfig())
        checked = degrade_geometric(rgb, depth, k, pair_rng(0, 0, frame), (1.0, 1.0),
                                    GeometricConfig(visibility_check=True))
        assert plain is not None and checked is not None
        assert plain.params.get("T_cam_virtual") == checked.params.get("T_cam_virtual")  # the same draws
        assert np.all(checked.mask >= plain.mask)  # only ever more holes
        extra += int(checked.mask.sum() - plain.mask.sum())
    assert extra > 0
    assert "visibility_check" not in config_record(GeometricConfig())  # old stores keep their identity
    assert config_record(GeometricConfig(visibility_check=True))["visibility_check"] is True


def test_draw_reference_pool() -> None:
    from r2c.data.references import ReferenceConfig, draw_reference

    scenes = {0: "a", 1: "a", 2: "a", 3: "b"}
    lengths = dict.fromkeys(scenes, 10)
    config = ReferenceConfig(True, 1.0, 0.0, 0.0)
    picks = [draw_reference(0, 0, f, scenes, lengths, config, pool=[0, 1, 3]) for f in range(40)]
    assert {p.episode_index for p in picks} == {1}
    # A val episode's own scene has only val episodes: it falls back to an unrelated training episode.
    assert draw_reference(0, 2, 0, scenes, lengths, config, pool=[3]).kind == "unrelated"


def test_demo_pairs_references_come_from_training_episodes(example_dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "demo"
    assert build(["--root", str(example_dataset), "--out", str(out), "--max-frames", "6", "--val-fraction", "0.5",
                  "--degradation", "appendix", "--reference-shares", "0.5", "0.5", "0"]) == 0
    metas = PairStore(out).metas
    split = {m["episode_index"]: m["split"] for m in metas}
    assert "val" in split.values()
    used = [m["reference"]["episode_index"] for m in metas if m["reference"]["kind"] != "none"]
    assert used and all(split[e] == "train" for e in used)
    assert json.loads((out / "build.json").read_text())["reference_pool"] == "train"
