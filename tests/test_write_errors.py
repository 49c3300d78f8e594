"""A full or read-only disk under an output: one sentence naming the path and the system's reason, exit status 2,
no temporary file left behind, and what was there before left whole.

The tests run as root, where permission bits stop nothing, so the disk is simulated: the ``disk`` fixture makes
every write under one folder fail as a full (or read-only) disk would (see :func:`disk`), or a test makes one
rename fail (a disk that fills up half-way through a command).
"""

from __future__ import annotations

import builtins
import errno
import io
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from r2c.cli import main

REPO = Path(__file__).resolve().parents[1]
SHIFTS = REPO / "datasets" / "examples" / "shifts-mini"
SMOKE = REPO / "recipes" / "smoke.yaml"
FULL = os.strerror(errno.ENOSPC)  # "No space left on device"
READ_ONLY = os.strerror(errno.EROFS)  # "Read-only file system"


def one_line(err: str) -> str:
    """The single error line of a command's stderr (progress bars and warnings aside)."""
    lines = [ln for ln in err.splitlines() if ln.startswith("r2c: error: ")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def leftovers(root: Path) -> list[str]:
    """Hidden entries under ``root``: the temporaries and staging folders of atomic writes."""
    return sorted(str(p.relative_to(root)) for p in root.rglob(".*")) if root.exists() else []


def folder_bytes(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture
def disk(monkeypatch: pytest.MonkeyPatch) -> Callable[..., None]:
    """``disk(folder, errno.ENOSPC | errno.EROFS)``: from now on every write under ``folder`` fails.

    A full disk lets ``open`` succeed (truncating an existing file, as a real one does) and fails the write; a
    read-only one fails the ``open``. Temporary files and folders cannot be made there either. Reads, and writes
    anywhere else, work as before.
    """

    def install(folder: Path, code: int = errno.ENOSPC) -> None:
        folder = Path(folder).resolve()
        reason = os.strerror(code)
        real_open, real_mkstemp, real_mkdtemp = builtins.open, tempfile.mkstemp, tempfile.mkdtemp

        def under(path: object) -> bool:
            return isinstance(path, (str, os.PathLike)) and Path(os.fspath(path)).resolve().is_relative_to(folder)

        def fake_open(file, mode="r", *args, **kwargs):
            if under(file) and any(c in mode for c in "wax+"):
                if code != errno.ENOSPC:
                    raise OSError(code, reason, os.fspath(file))
                real_open(file, mode, *args, **kwargs).close()
                raise OSError(code, reason)  # as write() raises it: no file name
            return real_open(file, mode, *args, **kwargs)

        def fake_mkstemp(*args, dir=None, **kwargs):
            if under(dir):
                raise OSError(code, reason, os.fspath(dir))
            return real_mkstemp(*args, dir=dir, **kwargs)

        def fake_mkdtemp(*args, dir=None, **kwargs):
            if under(dir):
                raise OSError(code, reason, os.fspath(dir))
            return real_mkdtemp(*args, dir=dir, **kwargs)

        monkeypatch.setattr(builtins, "open", fake_open)
        monkeypatch.setattr(io, "open", fake_open)
        monkeypatch.setattr(tempfile, "mkstemp", fake_mkstemp)
        monkeypatch.setattr(tempfile, "mkdtemp", fake_mkdtemp)

    return install


def fail_rename_to(monkeypatch: pytest.MonkeyPatch, name: str, code: int = errno.ENOSPC) -> None:
    """The disk fills up just before ``name`` is renamed into place (every other rename works)."""
    real_replace = os.replace

    def fake_replace(src, dst, *args, **kwargs):
        if Path(os.fspath(dst)).name == name:
            raise OSError(code, os.strerror(code), os.fspath(src), os.fspath(dst))
        return real_replace(src, dst, *args, **kwargs)

    monkeypatch.setattr(os, "replace", fake_replace)


# --- the helpers and the dispatcher's safety net ---------------------------------------------------------------


def test_atomic_write_on_a_full_disk_names_the_file_and_keeps_the_old_one(tmp_path: Path, monkeypatch) -> None:
    from r2c.atomic import atomic_write_json

    target = tmp_path / "results.json"
    target.write_text('{"old": 1}\n')

    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, FULL)

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OSError) as caught:
        atomic_write_json(target, {"new": 2})
    assert caught.value.errno == errno.ENOSPC and caught.value.filename == str(target)  # not the temporary's
    assert target.read_text() == '{"old": 1}\n'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.json"]


def test_dispatcher_turns_an_unanswered_write_error_into_one_sentence(monkeypatch, capsys) -> None:
    import r2c.cli

    def raising(err: OSError) -> Callable[..., int]:
        def dispatch(*args, **kwargs) -> int:
            raise err

        return dispatch

    monkeypatch.setattr(r2c.cli, "dispatch", raising(OSError(errno.ENOSPC, FULL, "outputs/x.json")))
    assert main(["bench", "etca"]) == 2
    assert one_line(capsys.readouterr().err) == f"r2c: error: cannot write outputs/x.json: {FULL}."
    monkeypatch.setattr(r2c.cli, "dispatch", raising(OSError(errno.EROFS, READ_ONLY)))
    assert main(["bench", "etca"]) == 2
    assert one_line(capsys.readouterr().err) == f"r2c: error: cannot write an output file: {READ_ONLY}."
    # Any other OSError may be a bug: it is not hidden behind a sentence.
    monkeypatch.setattr(r2c.cli, "dispatch", raising(FileNotFoundError(errno.ENOENT, "gone", "x")))
    with pytest.raises(FileNotFoundError):
        main(["bench", "etca"])


# --- build-pairs ------------------------------------------------------------------------------------------------

BUILD = ["build-pairs", "--max-frames", "1", "--no-references"]  # the bundled example dataset


def test_build_pairs_on_a_full_disk_is_one_sentence(tmp_path: Path, disk, capsys, monkeypatch) -> None:
    monkeypatch.setenv("TQDM_DISABLE", "1")
    out = tmp_path / "store"
    disk(out)
    assert main([*BUILD, "--out", str(out)]) == 2
    line = one_line(capsys.readouterr().err)
    assert f"cannot write {out / 'build.json'}: {FULL}." in line
    assert leftovers(tmp_path) == []


def test_build_pairs_removes_a_shard_whose_index_cannot_be_written(tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.setenv("TQDM_DISABLE", "1")
    out = tmp_path / "store"
    fail_rename_to(monkeypatch, "pairs.json")
    assert main([*BUILD, "--out", str(out)]) == 2
    line = one_line(capsys.readouterr().err)
    assert "pairs.json" in line and FULL in line
    assert not list((out / "shards").iterdir())  # no half shard: the next run starts it afresh
    assert leftovers(out) == []


# --- train ------------------------------------------------------------------------------------------------------


def test_train_on_a_full_disk_keeps_last_ckpt_and_leaves_no_tmp(tmp_path: Path, capsys, monkeypatch) -> None:
    from test_train import make_pair_store

    store = make_pair_store(tmp_path / "pairs", episodes=3, frames=3, size=(40, 40))
    run = tmp_path / "run"
    run.mkdir()
    (run / "last.ckpt").write_bytes(b"the previous run's weights")
    fail_rename_to(monkeypatch, "last.ckpt")
    code = main(["train", str(SMOKE), "--log=csv", "--data.num_workers=0", f"--data.root={store}",
                 "--trainer.max_steps=2", "--trainer.val_check_interval=2", "--data.crop_size=32",
                 "--data.batch_size=2", f"--trainer.default_root_dir={run}"])  # fmt: skip
    assert code == 2
    assert one_line(capsys.readouterr().err) == f"r2c: error: cannot write {run / 'last.ckpt'}: {FULL}."
    assert (run / "last.ckpt").read_bytes() == b"the previous run's weights"
    assert leftovers(run) == []  # no .last.ckpt.tmp


def test_checkpoints_are_written_atomically(tmp_path: Path, monkeypatch) -> None:
    import torch

    from r2c.train.cli import R2CLightningCLI
    from r2c.train.last_checkpoint import AtomicCheckpointIO

    cli = R2CLightningCLI(["--config", str(SMOKE), "--log=none", f"--trainer.default_root_dir={tmp_path}"])
    assert isinstance(cli.trainer.strategy.checkpoint_io, AtomicCheckpointIO)  # best.ckpt goes through it too

    best = tmp_path / "best.ckpt"
    best.write_bytes(b"old best")

    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, FULL)

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OSError, match="No space left") as caught:
        AtomicCheckpointIO().save_checkpoint({"w": torch.zeros(4)}, best)
    assert caught.value.filename == str(best)
    assert best.read_bytes() == b"old best" and leftovers(tmp_path) == []


# --- export onnx, export policy ---------------------------------------------------------------------------------


def test_export_onnx_to_a_read_only_disk_is_refused_before_the_export(tmp_path: Path, disk, capsys) -> None:
    out = tmp_path / "ro" / "model.onnx"
    out.parent.mkdir()
    disk(out.parent, errno.EROFS)
    # The checkpoint does not even exist: the output is checked first, before minutes of export and checks.
    assert main(["export", "onnx", str(tmp_path / "none.ckpt"), "--out", str(out)]) == 2
    assert one_line(capsys.readouterr().err) == f"r2c: error: cannot write {out}: {READ_ONLY}."
    assert not out.exists() and leftovers(tmp_path) == []


def fake_policy(folder: Path) -> Path:
    """A folder that looks like a saved LeRobot policy (the refusals happen before anything is read)."""
    from r2c.export.policy_export import REQUIRED

    folder.mkdir(parents=True)
    for name in REQUIRED:
        (folder / name).write_text("{}")
    return folder


def test_export_policy_refuses_a_folder_that_is_not_an_earlier_export(tmp_path: Path, capsys) -> None:
    src = fake_policy(tmp_path / "run")
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    assert main(["export", "policy", str(src), str(mine)]) == 2
    line = one_line(capsys.readouterr().err)
    assert str(mine) in line and "notes.txt" in line and "not an earlier policy export" in line
    assert (mine / "notes.txt").read_text() == "keep me"

    hidden = tmp_path / "hidden"
    (hidden / ".git").mkdir(parents=True)
    assert main(["export", "policy", str(src), str(hidden)]) == 2
    assert ".git" in one_line(capsys.readouterr().err)
    assert (hidden / ".git").is_dir()

    plain = tmp_path / "plain.txt"
    plain.write_text("x")
    assert main(["export", "policy", str(src), str(plain)]) == 2
    assert "exists and is not a folder" in one_line(capsys.readouterr().err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hidden", "mine", "plain.txt", "run"]  # no staging


def test_export_policy_on_a_full_disk_keeps_the_earlier_export(tmp_path: Path, disk, capsys) -> None:
    src = fake_policy(tmp_path / "run")
    dst = tmp_path / "shipped"
    dst.mkdir()
    (dst / "config.json").write_text('{"earlier": true}')
    (dst / "model.safetensors").write_bytes(b"earlier weights")
    before = folder_bytes(dst)
    disk(tmp_path)
    assert main(["export", "policy", str(src), str(dst)]) == 2
    assert one_line(capsys.readouterr().err) == f"r2c: error: cannot write {dst}: {FULL}."
    assert folder_bytes(dst) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run", "shipped"]


# --- eval -------------------------------------------------------------------------------------------------------

QUICK = [str(SHIFTS), "--family", "shift", "--displacements", "0.1"]


def test_eval_refuses_to_delete_hidden_files_of_the_old_results(tmp_path: Path, capsys) -> None:
    out = tmp_path / "eval"
    (out / ".git").mkdir(parents=True)
    (out / ".git" / "HEAD").write_text("ref: refs/heads/main\n")
    (out / "summary.csv").write_text("old")
    assert main(["eval", *QUICK, "--out", str(out)]) == 2
    assert ".git" in one_line(capsys.readouterr().err)
    assert (out / ".git" / "HEAD").is_file() and (out / "summary.csv").read_text() == "old"


def finished_pid() -> int:
    """The id of a process that has ended (so no longer runs)."""
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def test_eval_cleans_the_staging_folders_of_killed_runs_only(tmp_path: Path, capsys, disk) -> None:
    from r2c.atomic import _HOST

    out = tmp_path / "eval"
    killed = tmp_path / f".eval.new-{finished_pid()}@{_HOST}-abcd1234"
    legacy = tmp_path / ".eval.new-k1ll3d_x"  # named before staging folders carried a process id
    live = tmp_path / f".eval.new-{os.getpid()}@{_HOST}-live0000"  # a run going on beside this one
    elsewhere = tmp_path / f".eval.new-{finished_pid()}@another.host-efgh5678"  # shared file system
    for folder in (killed, legacy, live, elsewhere):
        (folder / "grids").mkdir(parents=True)
    old = time.time() - 3600
    os.utime(legacy, (old, old))
    assert main(["eval", *QUICK, "--out", str(out)]) == 0
    capsys.readouterr()
    assert not killed.exists() and not legacy.exists()
    assert live.is_dir() and elsewhere.is_dir()
    assert (out / "summary.csv").is_file()

    # A full disk afterwards: one sentence naming --out, the results of the run above whole, no staging left.
    before = folder_bytes(out)
    disk(tmp_path)
    assert main(["eval", *QUICK, "--out", str(out)]) == 2
    assert one_line(capsys.readouterr().err) == f"r2c: error: cannot write {out}: {FULL}."
    assert folder_bytes(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["eval", live.name, elsewhere.name])


# --- bench, pose ------------------------------------------------------------------------------------------------


def test_bench_json_on_a_full_disk_is_refused_before_the_bench_runs(tmp_path: Path, disk, capsys,
                                                                    monkeypatch) -> None:
    import r2c.benchmarks.etca as etca

    report = tmp_path / "out" / "etca.json"
    report.parent.mkdir()
    report.write_text('{"old": true}')

    def no_run(*args, **kwargs):
        raise AssertionError("the bench ran before --json was checked")

    with monkeypatch.context() as patch:
        patch.setattr(etca, "run_benchmark", no_run)
        disk(report.parent)
        assert main(["bench", "etca", "--episodes", "1", "--json", str(report)]) == 2
        assert one_line(capsys.readouterr().err) == f"r2c: error: cannot write {report}: {FULL}."
    assert report.read_text() == '{"old": true}' and leftovers(tmp_path) == []


def test_bench_json_write_failing_at_the_end_keeps_the_old_report(tmp_path: Path, capsys, monkeypatch) -> None:
    report = tmp_path / "etca.json"
    report.write_text('{"old": true}')
    fail_rename_to(monkeypatch, "etca.json")
    assert main(["bench", "etca", "--episodes", "1", "--json", str(report)]) == 2
    assert one_line(capsys.readouterr().err) == f"r2c: error: cannot write {report}: {FULL}."
    assert report.read_text() == '{"old": true}' and leftovers(tmp_path) == []


def test_pose_charuco_out_is_checked_before_the_result_is_printed(tmp_path: Path, disk, capsys,
                                                                  monkeypatch) -> None:
    import r2c.runtime.pose_cli as pose_cli

    def no_solve(*args, **kwargs):
        raise AssertionError("the pose was solved before --out was checked")

    monkeypatch.setattr(pose_cli, "estimate_pose_charuco", no_solve)
    out = tmp_path / "ro" / "calibration.json"
    out.parent.mkdir()
    disk(out.parent, errno.EROFS)
    intrinsics = tmp_path / "k.json"
    intrinsics.write_text(json.dumps({"K_src": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "K_dst": [[1, 0, 0], [0, 1, 0],
                                      [0, 0, 1]], "dst_size": [4, 4]}))  # fmt: skip
    code = main(["pose", "charuco", "--nominal", str(tmp_path / "a.png"), "--moved", str(tmp_path / "b.png"),
                 "--intrinsics", str(intrinsics), "--out", str(out)])  # fmt: skip
    captured = capsys.readouterr()
    assert code == 2 and captured.out == ""
    assert one_line(captured.err) == f"r2c: error: cannot write {out}: {READ_ONLY}."


def test_pose_board_on_a_full_disk_keeps_the_old_board(tmp_path: Path, disk, capsys, monkeypatch) -> None:
    board = tmp_path / "board.png"
    assert main(["pose", "board", "--out", str(board), "--dpi", "20"]) == 0
    before = board.read_bytes()
    disk(tmp_path)
    assert main(["pose", "board", "--out", str(board), "--dpi", "30"]) == 2
    assert one_line(capsys.readouterr().err) == f"r2c: error: cannot write {board}: {FULL}."
    monkeypatch.undo()  # the disk has room again
    assert board.read_bytes() == before
    # The disk fills up between the check and the write: the board is still written whole or not at all.
    fail_rename_to(monkeypatch, "board.png")
    assert main(["pose", "board", "--out", str(board), "--dpi", "30"]) == 2
    assert one_line(capsys.readouterr().err) == f"r2c: error: cannot write {board}: {FULL}."
    assert board.read_bytes() == before and leftovers(tmp_path) == []
