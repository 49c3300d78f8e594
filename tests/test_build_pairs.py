"""`r2c build-pairs` on real LeRobot datasets, run the way a user runs it (``r2c.cli.main`` or the console script)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from lerobot_fixtures import IMAGE_KEY, VIDEO_KEY, WRIST_KEY, FixtureSpec, corrupt_video, make_dataset, render_frame

from r2c.cli import main as r2c_main
from r2c.data.pair_store import PairStore

REPO = Path(__file__).resolve().parents[1]
R2C = REPO / ".venv" / "bin" / "r2c"


def run_cli(args: list[str], capsys) -> tuple[int, str, str]:
    code = r2c_main(["build-pairs", *args])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def descendants(pid: int) -> list[int]:
    """Process ids of every descendant of ``pid`` (Linux /proc)."""
    parents: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        parents.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    found, todo = [], [pid]
    while todo:
        for child in parents.get(todo.pop(), []):
            found.append(child)
            todo.append(child)
    return found


def store_files(root: Path) -> dict[str, bytes]:
    """Every non-hidden file of a store, by relative path (hidden files are atomic-write leftovers)."""
    return {
        str(p.relative_to(root)): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and not any(part.startswith(".") for part in p.relative_to(root).parts)
    }


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> Path:
    """3 episodes (6, 5, 7 frames), 64x64, video + wrist video + image camera."""
    return make_dataset(tmp_path_factory.mktemp("lerobot") / "small")


@pytest.fixture(scope="module")
def longer(tmp_path_factory) -> Path:
    """8 episodes of 12 frames, for worker-count and kill/resume runs."""
    return make_dataset(tmp_path_factory.mktemp("lerobot") / "longer", FixtureSpec(episode_lengths=(12,) * 8))


@pytest.fixture(scope="module")
def small_store(small, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("stores") / "small"
    code = r2c_main(["build-pairs", "--root", str(small), "--out", str(out), "--val-fraction", "0.34", "--seed", "7"])
    assert code == 0
    return out


def test_video_camera_store(small, small_store):
    store = PairStore(small_store)
    assert len(store) == 6 + 5 + 7
    metas = store.metas
    assert {m["camera"] for m in metas} == {VIDEO_KEY}  # the default camera: first video key, not the wrist one
    for i in range(len(store)):
        pair = store[i]
        inp, target, mask = pair["input"], pair["target"], pair["mask"]
        assert inp.dtype == np.uint8 and inp.shape == (64, 64, 3) and mask.dtype == bool and mask.shape == (64, 64)
        assert_valid_pixels_follow_target(pair)
        assert (inp[mask] == 0).all()  # every missing pixel is black
        meta = pair["meta"]
        for key in ("split", "episode_index", "frame_index", "seed", "severity", "degradation", "kind", "timestamp"):
            assert key in meta
        assert meta["root"] == str(small.resolve()) and meta["repo_id"] and meta["revision"]
        # The target is the decoded frame (AV1 is lossy: close to the rendered scene, not equal).
        rendered, _ = render_frame((64, 64), meta["episode_index"], meta["frame_index"])
        assert np.abs(target.astype(int) - rendered).mean() < 8
    # The split is by whole episodes and both splits exist.
    by_episode: dict[int, set[str]] = {}
    for m in metas:
        by_episode.setdefault(m["episode_index"], set()).add(m["split"])
    assert all(len(s) == 1 for s in by_episode.values())
    assert {next(iter(s)) for s in by_episode.values()} == {"train", "val"}
    assert len(PairStore(small_store, split="val")) + len(PairStore(small_store, split="train")) == len(store)
    assert any(m["missing_fraction"] > 0 for m in metas)
    manifest = json.loads((small_store / "manifest.json").read_text())
    assert manifest["source"]["camera"] == VIDEO_KEY and manifest["num_pairs"] == len(store)
    import cv2

    preview = cv2.imread(str(small_store / "preview.png"))
    assert preview is not None and preview.shape[1] > 3 * 64


def test_image_camera_is_lossless_and_resized(small, tmp_path, capsys):
    out = tmp_path / "side"
    code, stdout, _ = run_cli(["--root", str(small), "--out", str(out), "--camera", IMAGE_KEY, "--stride", "2"], capsys)
    assert code == 0 and "store complete" in stdout
    store = PairStore(out)
    assert len(store) == 3 + 3 + 4  # every 2nd frame of 6, 5 and 7
    for pair in store:
        meta = pair["meta"]
        assert meta["frame_index"] % 2 == 0
        rendered, _ = render_frame((64, 64), meta["episode_index"], meta["frame_index"])
        np.testing.assert_array_equal(pair["target"], rendered[:, ::-1])  # PNG frames come back exactly
    resized = tmp_path / "resized"
    code, _, _ = run_cli(
        ["--root", str(small), "--out", str(resized), "--camera", IMAGE_KEY, "--size", "40", "56", "--max-frames", "2"],
        capsys,
    )
    assert code == 0
    store = PairStore(resized)
    assert len(store) == 6 and store[0]["input"].shape == (40, 56, 3)
    assert sorted({m["frame_index"] for m in store.metas if m["episode_index"] == 2}) == [0, 6]


def test_wrist_camera_can_be_chosen(small, tmp_path, capsys):
    code, _, _ = run_cli(["--root", str(small), "--out", str(tmp_path / "w"), "--camera", WRIST_KEY], capsys)
    assert code == 0 and PairStore(tmp_path / "w")[0]["meta"]["camera"] == WRIST_KEY


def test_severity_scales_the_damage(small, tmp_path, capsys):
    means = []
    for lo in ("0.1", "0.9"):
        out = tmp_path / f"s{lo}"
        assert run_cli(["--root", str(small), "--out", str(out), "--severity", lo, lo], capsys)[0] == 0
        means.append(np.mean([m["missing_fraction"] for m in PairStore(out).metas]))
    assert means[0] < means[1]


def test_workers_and_resume_after_kill_give_identical_bytes(longer, tmp_path, capsys):
    args = ["--root", str(longer), "--size", "192", "192", "--seed", "3"]
    one, two, killed = tmp_path / "one", tmp_path / "two", tmp_path / "killed"
    assert run_cli([*args, "--out", str(one)], capsys)[0] == 0
    assert run_cli([*args, "--out", str(two), "--workers", "2"], capsys)[0] == 0
    reference = store_files(one)
    assert store_files(two) == reference

    # A user's run with 2 workers, killed with SIGKILL once the first shard is complete (so mid-way through
    # the others); its worker processes must not outlive it.
    env = {**os.environ, "TQDM_DISABLE": "1"}
    cmd = [str(R2C), "build-pairs", *args, "--out", str(killed), "--workers", "2"]
    proc = subprocess.Popen(cmd, env=env, cwd=tmp_path)
    deadline = time.monotonic() + 120
    while not list(killed.glob("shards/*/pairs.json")) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    children = descendants(proc.pid)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (killed / "manifest.json").exists(), "the run finished before it could be killed"
    assert children, "the run had no worker processes"
    deadline = time.monotonic() + 15
    while any(Path(f"/proc/{pid}").exists() for pid in children) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(Path(f"/proc/{pid}").exists() for pid in children), "worker processes outlived the build"
    with pytest.raises(Exception, match="incomplete"):
        PairStore(killed)
    code, stdout, _ = run_cli([*args, "--out", str(killed)], capsys)
    assert code == 0
    assert " 0 already done" not in stdout  # finished shards were kept, not rebuilt
    assert store_files(killed) == reference


def test_job_array_slices_build_one_store(small, small_store, tmp_path, capsys):
    out = tmp_path / "array"
    base = ["--root", str(small), "--out", str(out), "--val-fraction", "0.34", "--seed", "7", "--num-shards", "2"]
    code, stdout, _ = run_cli([*base, "--shard-index", "1"], capsys)
    assert code == 0 and not (out / "manifest.json").exists() and "not built yet" in stdout
    code, stdout, _ = run_cli([*base, "--shard-index", "0"], capsys)
    assert code == 0 and "store complete" in stdout
    assert store_files(out) == store_files(small_store)


def test_other_arguments_are_refused_on_an_existing_store(small, small_store, capsys):
    code, _, err = run_cli(["--root", str(small), "--out", str(small_store), "--seed", "8"], capsys)
    assert code == 2 and "different arguments" in err and "seed" in err


def assert_valid_pixels_follow_target(pair: dict) -> None:
    """Surviving pixels stay aligned with G0: exact copies for appendix pairs without a camera (photometric)
    change; for geometric pairs the round trip's resampled values, which match G0 on most pixels."""
    valid, meta = ~pair["mask"], pair["meta"]
    same = (pair["input"] == pair["target"]).all(axis=2)[valid]
    if meta.get("photometric"):
        return  # every valid pixel may carry the drawn exposure / white balance / noise
    if meta["degradation"] == "appendix" or meta["kind"] == "clean":
        assert same.all()
    else:
        assert same.mean() > 0.5  # textures shift by a pixel here and there


def _one_clear_line(err: str) -> str:
    # The progress bar (tqdm, on stderr) is not part of the error; everything else is.
    lines = [line for line in err.splitlines() if line.strip() and "frames/s" not in line and "%|" not in line]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert lines[0].startswith("r2c: error: ")
    return lines[0]


@pytest.mark.parametrize(
    ("extra", "expected"),
    [
        (["--camera", "observation.images.nope"], "available: observation.images.front"),
        (["--size", "0", "64"], "--size"),
        (["--severity", "0.8", "0.2"], "--severity"),
        (["--severity", "0", "1.5"], "--severity"),
        (["--val-fraction", "1.0"], "--val-fraction"),
        (["--workers", "0"], "--workers"),
        (["--num-shards", "2", "--shard-index", "2"], "--shard-index"),
        (["--view-shading", "1.5"], "--view-shading"),
    ],
)
def test_bad_arguments_fail_with_one_sentence(small, tmp_path, capsys, extra, expected):
    code, _, err = run_cli(["--root", str(small), "--out", str(tmp_path / "bad"), *extra], capsys)
    assert code == 2
    assert expected in _one_clear_line(err)
    assert not (tmp_path / "bad").exists()


def test_missing_and_foreign_paths(tmp_path, capsys):
    code, _, err = run_cli(["--root", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "does not exist" in _one_clear_line(err)
    (tmp_path / "plain").mkdir()
    code, _, err = run_cli(["--root", str(tmp_path / "plain"), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "not a LeRobot dataset" in _one_clear_line(err)


@pytest.fixture(scope="module")
def corrupt(tmp_path_factory) -> tuple[Path, Path]:
    root = make_dataset(tmp_path_factory.mktemp("lerobot") / "corrupt", FixtureSpec(video_file_per_episode=True))
    return root, corrupt_video(root, episode=1)


def test_corrupt_video_stops_naming_episode_and_file(corrupt, tmp_path, capsys):
    root, bad_file = corrupt
    code, _, err = run_cli(["--root", str(root), "--out", str(tmp_path / "o")], capsys)
    line = _one_clear_line(err)
    assert code == 2 and "episode 1" in line and str(bad_file) in line and "--on-error skip" in line
    assert not (tmp_path / "o" / "manifest.json").exists()


def test_corrupt_video_skipped_on_request(corrupt, tmp_path, capsys):
    root, bad_file = corrupt
    out = tmp_path / "o"
    code, stdout, _ = run_cli(["--root", str(root), "--out", str(out), "--on-error", "skip", "--workers", "2"], capsys)
    assert code == 0 and "1 skipped" in stdout
    skipped = json.loads((out / "skipped.json").read_text())["skipped"]
    assert [s["episode_index"] for s in skipped] == [1] and skipped[0]["file"] == str(bad_file)
    store = PairStore(out)
    assert sorted({m["episode_index"] for m in store.metas}) == [0, 2] and len(store) == 6 + 7
    assert not (out / "shards" / "episode_000001").exists()


def test_example_dataset_default_root(example_dataset, tmp_path, capsys):
    # No --root: the bundled example dataset is the default.
    out = tmp_path / "example"
    code, _, _ = run_cli(["--out", str(out), "--max-frames", "2", "--workers", "2"], capsys)
    assert code == 0
    store = PairStore(out)
    assert len(store) >= 2
    assert store[0]["meta"]["camera"] == "observation.images.agentview"  # not the wrist camera
    assert store[0]["meta"]["root"] == str(example_dataset.resolve())
    assert (out / "preview.png").is_file()


def test_example_dataset_geometric(example_dataset, tmp_path, capsys):
    out = tmp_path / "geometric"
    code, _, _ = run_cli(
        ["--root", str(example_dataset), "--out", str(out), "--degradation", "geometric", "--max-frames", "2"], capsys
    )
    assert code == 0
    store = PairStore(out)
    metas = store.metas
    assert {m["degradation"] for m in metas} == {"geometric"}
    moved = [m for m in metas if m["kind"] != "clean"]
    assert moved and all(m["missing_fraction"] > 0 for m in moved)
    for pair in store:
        assert_valid_pixels_follow_target(pair)


def test_console_script_help():
    result = subprocess.run([str(R2C), "build-pairs", "--help"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0
    for flag in ("--repo-id", "--root", "--out", "--camera", "--stride", "--max-frames", "--size", "--severity"):
        assert flag in result.stdout
    for flag in ("--val-fraction", "--seed", "--workers", "--on-error", "--num-shards", "--shard-index"):
        assert flag in result.stdout
    assert sys.executable  # the suite runs inside the project venv


@pytest.fixture(scope="module")
def with_depth(tmp_path_factory) -> Path:
    """3 episodes with a LeRobot depth video and per-frame intrinsics for the front camera."""
    return make_dataset(tmp_path_factory.mktemp("lerobot") / "depth", FixtureSpec(depth=True))


def test_mix_records_the_degradation_of_each_pair(with_depth, tmp_path, capsys):
    out = tmp_path / "mix"
    code, _, _ = run_cli(
        ["--root", str(with_depth), "--out", str(out), "--degradation", "mix", "--size", "96", "96"], capsys
    )
    assert code == 0
    store = PairStore(out)
    kinds = {m["degradation"] for m in store.metas}
    assert kinds == {"appendix", "geometric"}
    for pair in store:
        meta = pair["meta"]
        assert (pair["input"][pair["mask"]] == 0).all()
        assert_valid_pixels_follow_target(pair)
        if meta["degradation"] == "geometric" and meta["kind"] != "clean":
            assert len(meta["T_cam_virtual"]) == 16 and 0 <= meta["shift_m"] <= 0.5
    assert json.loads((out / "build.json").read_text())["degradation"] == "mix"
    # The geometric path is as deterministic as the appendix one.
    again = tmp_path / "mix2"
    args = ["--root", str(with_depth), "--out", str(again), "--degradation", "mix", "--size", "96", "96"]
    assert run_cli([*args, "--workers", "2"], capsys)[0] == 0
    assert store_files(again) == store_files(out)


def test_auto_degradation_follows_the_dataset(with_depth, small_store, tmp_path, capsys):
    # The default: mix pairs where the camera has depth and intrinsics, the depth-free appendix pairs elsewhere.
    out = tmp_path / "auto"
    code, printed, _ = run_cli(["--root", str(with_depth), "--out", str(out), "--size", "96", "96"], capsys)
    assert code == 0 and "--degradation auto -> mix" in printed
    assert json.loads((out / "build.json").read_text())["degradation"] == "mix"
    assert {m["degradation"] for m in PairStore(out).metas} == {"appendix", "geometric"}
    # The same bytes as asking for mix by name; and without depth, auto is appendix.
    named = tmp_path / "named"
    assert run_cli(["--root", str(with_depth), "--out", str(named), "--size", "96", "96", "--degradation", "mix"],
                   capsys)[0] == 0
    assert store_files(named) == store_files(out)
    assert json.loads((small_store / "build.json").read_text())["degradation"] == "appendix"


def test_geometric_needs_depth_and_intrinsics(small, tmp_path, capsys):
    code, _, err = run_cli(["--root", str(small), "--out", str(tmp_path / "g"), "--degradation", "geometric"], capsys)
    line = _one_clear_line(err)
    assert code == 2 and "needs a depth feature" in line and "--degradation appendix" in line


def _warnings(err: str) -> list[str]:
    return [ln for ln in err.splitlines() if ln.startswith("build-pairs: warning:")]


def test_one_episode_store_warns_and_training_says_why(tmp_path, capsys):
    from r2c.data.datamodule import R2CDataModule
    from r2c.errors import R2CError

    root = make_dataset(tmp_path / "one", FixtureSpec(episode_lengths=(4,)))
    out = tmp_path / "o"
    code, _, err = run_cli(["--root", str(root), "--out", str(out), "--degradation", "appendix"], capsys)
    assert code == 0
    lines = _warnings(err)
    assert len(lines) == 1 and "no validation pairs" in lines[0] and "only episode went to train" in lines[0]
    assert "--val-fraction 0.1 of 1 episode rounds to 0" in lines[0]
    with pytest.raises(R2CError) as raised:
        R2CDataModule(root=str(out)).check()
    message = str(raised.value)
    assert "no validation pairs" in message and "--val-fraction 0.1 of 1 episode rounds to 0" in message
    assert "--val-fraction > 0" not in message and "\n" not in message


def test_skipped_only_val_episode_warns_and_training_names_it(corrupt, tmp_path, capsys):
    from r2c.data.build_pairs import split_episodes
    from r2c.data.datamodule import R2CDataModule
    from r2c.errors import R2CError

    root, _ = corrupt
    seed = next(s for s in range(100) if split_episodes([0, 1, 2], 0.1, s)[1] == "val")  # the corrupt episode
    out = tmp_path / "o"
    code, _, err = run_cli(["--root", str(root), "--out", str(out), "--on-error", "skip", "--seed", str(seed)], capsys)
    assert code == 0
    lines = _warnings(err)
    assert len(lines) == 1 and "no validation pairs" in lines[0]
    assert "validation episode 1 could not be read" in lines[0]
    with pytest.raises(R2CError, match="validation episode 1 could not be read and was left out by --on-error skip"):
        R2CDataModule(root=str(out)).check()


def test_store_with_both_splits_does_not_warn(small, tmp_path, capsys):
    out = tmp_path / "o"
    code, _, err = run_cli(["--root", str(small), "--out", str(out), "--val-fraction", "0.34", "--seed", "7",
                            "--max-frames", "2"], capsys)
    assert code == 0 and not _warnings(err)


def test_empty_split_reasons_from_the_manifest():
    from r2c.data.empty_split import empty_split_reason

    one = [{"name": "episode_000000", "count": 4, "episode_index": 0, "split": "val"}]
    build = {"val_fraction": 0.7, "dataset": {"total_episodes": 1}}
    assert empty_split_reason(one, [], build, "val") is None
    what, _ = empty_split_reason(one, [], build, "train")
    assert what.startswith("its only episode went to val (--val-fraction 0.7 of 1 episode rounds to 1)")
    two = [{**one[0], "split": "train"}, {**one[0], "episode_index": 1, "split": "train"}]
    assert empty_split_reason(two, [], {"val_fraction": 0.0}, "val") == (
        "it was built with --val-fraction 0", "--val-fraction > 0")


def test_every_episode_unreadable_is_an_error_not_an_empty_store(tmp_path, capsys):
    root = make_dataset(tmp_path / "all-bad", FixtureSpec(episode_lengths=(3, 3), video_file_per_episode=True))
    for episode in (0, 1):
        corrupt_video(root, episode=episode)
    out = tmp_path / "o"
    code, stdout, err = run_cli(["--root", str(root), "--out", str(out), "--on-error", "skip"], capsys)
    line = _one_clear_line(err)
    assert code == 2 and "no pairs were built" in line and "all 2 episodes" in line and "skipped.json" in line
    assert "store complete" not in stdout
    assert not (out / "manifest.json").exists() and not (out / "preview.png").exists()
    assert sorted(s["shard"] for s in json.loads((out / "skipped.json").read_text())["skipped"]) == [
        "episode_000000",
        "episode_000001",
    ]


def test_out_below_a_file_is_refused_before_the_dataset_is_read(tmp_path, capsys):
    plain = tmp_path / "plain.txt"
    plain.write_text("x")
    # The dataset does not exist either: the --out check must come first (nothing is opened or built).
    code, _, err = run_cli(["--root", str(tmp_path / "nowhere"), "--out", str(plain / "store")], capsys)
    line = _one_clear_line(err)
    assert code == 2 and "--out" in line and "is a file, not a folder" in line
    code, _, err = run_cli(["--root", str(tmp_path / "nowhere"), "--out", str(plain)], capsys)
    assert code == 2 and "exists and is not a folder" in _one_clear_line(err)


def test_pairs_carry_references_and_camera_effects(with_depth, tmp_path, capsys):
    # Each pair records its reference (another episode of the same scene, an unrelated one, or none) and the
    # photometric draw; the reference image is readable through PairStore and deterministic with the seed.
    groups = tmp_path / "groups.json"
    groups.write_text(json.dumps([[0, 1], [2]]))
    out = tmp_path / "refs"
    args = ["--root", str(with_depth), "--size", "64", "64", "--reference-groups", str(groups), "--photometric", "1"]
    assert run_cli([*args, "--out", str(out)], capsys)[0] == 0
    store = PairStore(out)
    kinds = set()
    for pair in store:
        meta, ref = pair["meta"], pair["reference"]
        pick = meta["reference"]
        kinds.add(pick["kind"])
        assert (ref is None) == (pick["kind"] == "none")
        if pick["kind"] == "same-scene":
            assert {meta["episode_index"], pick["episode_index"]} == {0, 1}
        if pick["kind"] == "unrelated":
            assert (meta["episode_index"] == 2) != (pick["episode_index"] == 2)
        if ref is not None:
            assert ref.dtype == np.uint8 and ref.shape == (64, 64, 3)
        if meta["kind"] != "clean":
            assert meta["photometric"] is True and "exposure_stops" in meta
    assert "same-scene" in kinds and kinds <= {"same-scene", "unrelated", "none"}
    again = tmp_path / "refs2"
    assert run_cli([*args, "--out", str(again), "--workers", "2"], capsys)[0] == 0
    assert store_files(again) == store_files(out)
    plain = tmp_path / "plain"
    assert run_cli(["--root", str(with_depth), "--size", "64", "64", "--no-references", "--out", str(plain)], capsys)[
        0
    ] == 0
    assert all(p["reference"] is None and "reference" not in p["meta"] for p in PairStore(plain))


def test_bad_reference_groups_are_one_sentence(with_depth, tmp_path, capsys):
    groups = tmp_path / "groups.json"
    groups.write_text(json.dumps([[0, 1], [1]]))
    code, _, err = run_cli(["--root", str(with_depth), "--out", str(tmp_path / "o"), "--reference-groups",
                            str(groups)], capsys)
    assert code == 2 and "two groups" in _one_clear_line(err)


def test_reference_images_can_be_left_unread(with_depth, tmp_path, capsys):
    out = tmp_path / "refs"
    assert run_cli(["--root", str(with_depth), "--size", "64", "64", "--out", str(out)], capsys)[0] == 0
    with_refs, without = PairStore(out), PairStore(out, references=False)
    assert any(p["reference"] is not None for p in with_refs)
    assert all(p["reference"] is None for p in without)
    assert [p["meta"] for p in without] == [p["meta"] for p in with_refs]  # the record stays; only the image is skipped
