"""Bad input found by a user: each is one sentence on stderr and exit status 2 (or an R2CError), never a traceback,
and leaves nothing half-written. Also two rollout bookkeeping bugs (the episode clock, the pose frame)."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from r2c.cli import main
from r2c.errors import R2CError

ROOT = Path(__file__).resolve().parents[1]
SHIFTS = ROOT / "datasets" / "examples" / "shifts-mini"
MODEL = ROOT / "export" / "r2c-fast-libero.onnx"
K = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])


def _one_sentence(err: str) -> str:
    """The error line of ``r2c`` (``r2c: error: ...``): one line, no traceback."""
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("r2c: error: "), err
    return lines[0]


# ----------------------------------------------------------------------------------------------- r2c pose


@pytest.fixture(scope="module")
def board_images(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Nominal and moved views of the default board (as in tests/test_pose.py), as PNG files."""
    from test_pose import look_at

    from r2c.runtime import CharucoSpec, render_board

    folder = tmp_path_factory.mktemp("board")
    spec = CharucoSpec()
    T_nom = look_at(np.array([0.14, -0.35, -0.55]), np.array([0.14, 0.1, 0.0]))
    T_moved = look_at(np.array([0.30, -0.30, -0.50]), np.array([0.15, 0.1, 0.0]))
    for name, T in (("nominal", T_nom), ("moved", T_moved)):
        cv2.imwrite(str(folder / f"{name}.png"), cv2.cvtColor(render_board(spec, K, T, (480, 640)), cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(folder / "blank.png"), np.full((480, 640, 3), 128, np.uint8))
    return folder


def _charuco(board: Path, cams: Path, out: Path, moved: str = "moved.png") -> list[str]:
    return ["pose", "charuco", "--nominal", str(board / "nominal.png"), "--moved", str(board / moved),
            "--intrinsics", str(cams), "--out", str(out)]  # fmt: skip


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"dst_size": ["a", "b", "c"]}, "dst_size"),
        ({"dst_size": [480]}, "dst_size"),
        ({"dst_size": [0, 640]}, "dst_size"),
        ({"dst_size": "480x640"}, "dst_size"),
        ({"K_src": [[600.0, 0, 319.5], [0, 600.0, 239.5]]}, "K_src"),
        ({"K_dst": [[0.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]]}, "K_dst"),
        ({"K_src": [[float("nan"), 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]]}, "K_src"),
        ({"K_dst": "K"}, "K_dst"),
    ],
)
def test_pose_charuco_refuses_a_bad_intrinsics_file(board_images: Path, tmp_path: Path, capsys, change: dict,
                                                     message: str) -> None:  # fmt: skip
    cams = tmp_path / "cams.json"
    cams.write_text(json.dumps({"K_src": K.tolist(), "K_dst": K.tolist(), "dst_size": [480, 640], **change}))
    out = tmp_path / "cal.json"
    assert main(_charuco(board_images, cams, out)) == 2
    line = _one_sentence(capsys.readouterr().err)
    assert message in line and "cams.json" in line
    assert not out.exists()


def test_pose_charuco_refusal_is_one_sentence_on_stderr_and_exit_2(board_images: Path, tmp_path: Path,
                                                                   capsys) -> None:  # fmt: skip
    cams = tmp_path / "cams.json"
    cams.write_text(json.dumps({"K_src": K.tolist(), "K_dst": K.tolist(), "dst_size": [480, 640]}))
    out = tmp_path / "cal.json"
    assert main(_charuco(board_images, cams, out, moved="blank.png")) == 2
    captured = capsys.readouterr()
    assert "refused" in _one_sentence(captured.err) and "moved camera" in captured.err
    assert captured.out == ""
    assert not out.exists()


@pytest.mark.parametrize(("moved", "message"), [("none.png", "--moved .* does not exist"),
                                                 ("cams.json", "cannot read --moved .* as an image")])  # fmt: skip
def test_pose_charuco_names_an_unreadable_image_in_one_sentence(board_images: Path, tmp_path: Path, capsys,
                                                                moved: str, message: str) -> None:  # fmt: skip
    cams = tmp_path / "cams.json"
    cams.write_text(json.dumps({"K_src": K.tolist(), "K_dst": K.tolist(), "dst_size": [480, 640]}))
    out = tmp_path / "cal.json"
    argv = _charuco(board_images, cams, out)
    argv[argv.index("--moved") + 1] = str(tmp_path / moved)
    assert main(argv) == 2
    assert re.search(message, _one_sentence(capsys.readouterr().err))
    assert not out.exists()


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--dpi", "0"], "DPI"),
        (["--dpi", "-300"], "DPI"),
        (["--dpi", "3"], "marker"),  # markers of a few pixels: OpenCV cannot draw them
        (["--dpi", "1000000"], "megapixels"),
        (["--square-mm", "0"], "--square-mm"),
        (["--square-mm", "inf"], "--square-mm"),
        (["--marker-mm", "nan"], "--marker-mm"),
        (["--marker-mm", "-3"], "--marker-mm"),
        (["--squares", "7", "0"], "2x2"),
    ],
)
def test_pose_board_refuses_bad_numbers(tmp_path: Path, capsys, flags: list[str], message: str) -> None:
    out = tmp_path / "board.png"
    assert main(["pose", "board", "--out", str(out), *flags]) == 2
    assert message in _one_sentence(capsys.readouterr().err)
    assert not out.exists()


def test_write_board_refuses_a_bad_dpi(tmp_path: Path) -> None:
    from r2c.runtime.charuco import write_board

    for dpi in (0, 2.5, "300", True):
        with pytest.raises(R2CError, match="DPI"):
            write_board(tmp_path / "b.png", dpi=dpi)  # type: ignore[arg-type]
    assert not list(tmp_path.iterdir())


# ----------------------------------------------------------------------------------------------- r2c bench


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--sizes", "0x0"], "--sizes 0x0"),
        (["--sizes", "64x64", "640x0"], "--sizes 640x0"),
        (["--sizes", "100000x100000"], "--sizes"),
        (["--repeats", "0"], "--repeats"),
        (["--max-gap", "-1"], "--max-gap"),
    ],
)
def test_bench_reproject_refuses_bad_sizes(tmp_path: Path, capsys, flags: list[str], message: str) -> None:
    out = tmp_path / "bench.json"
    assert main(["bench", "reproject", *flags, "--json", str(out)]) == 2
    assert message in _one_sentence(capsys.readouterr().err)
    assert not out.exists()


# ----------------------------------------------------------------------------------------------- shift sets


@pytest.fixture
def bad_reference_set(tmp_path: Path) -> tuple[Path, str, str]:
    """A copy of shifts-mini whose first scene has a 64x96 reference: (set, scene, an item of that scene)."""
    root = tmp_path / "shifts"
    shutil.copytree(SHIFTS, root)
    manifest = json.loads((root / "manifest.json").read_text())
    scene = manifest["scenes"][0]
    cv2.imwrite(str(root / "scenes" / scene["id"] / scene["references"][0]["file"]), np.zeros((64, 96, 3), np.uint8))
    item = next(it["id"] for it in manifest["items"] if it["scene"] == scene["id"])
    return root, scene["id"], item


def test_shift_set_refuses_a_reference_of_another_size(bad_reference_set: tuple[Path, str, str]) -> None:
    from r2c.evaluation.shiftset import ShiftSet

    root, scene, item = bad_reference_set
    shifts = ShiftSet(root)
    index = next(i for i, it in enumerate(shifts.items) if it["id"] == item and it["scene"] == scene)
    with pytest.raises(R2CError, match=rf"item {item} \(scene {scene}\).* is 64x96 .* nominal view is 128x128"):
        shifts[index]


def test_eval_refuses_a_reference_of_another_size(bad_reference_set: tuple[Path, str, str], tmp_path: Path,
                                                  capsys) -> None:  # fmt: skip
    root, scene, _ = bad_reference_set
    out = tmp_path / "eval"
    assert main(["eval", str(root), "--out", str(out), "--displacements", "0.1", "--grids", "0"]) == 2
    line = _one_sentence(capsys.readouterr().err)
    assert scene in line and "64x96" in line and "128x128" in line
    assert not out.exists()


def test_eval_refuses_negative_grids(tmp_path: Path, capsys) -> None:
    out = tmp_path / "eval"
    assert main(["eval", str(SHIFTS), "--out", str(out), "--grids", "-1"]) == 2
    assert "--grids" in _one_sentence(capsys.readouterr().err)
    assert not out.exists()


# ----------------------------------------------------------------------------------------------- r2c demo


def test_demo_checks_its_inputs_before_the_work(tmp_path: Path, capsys) -> None:
    pairs = tmp_path / "pairs"
    argv = ["demo", "--pairs", str(pairs), "--run-dir", str(tmp_path / "run"), "--onnx", str(tmp_path / "m.onnx"),
            "--out", str(tmp_path / "out")]  # fmt: skip
    assert main([*argv, "--shifts", str(tmp_path / "MISSING")]) == 2
    assert "MISSING" in _one_sentence(capsys.readouterr().err)
    assert main([*argv, "--dataset", str(tmp_path / "NODATA")]) == 2
    assert "NODATA" in _one_sentence(capsys.readouterr().err)
    assert not pairs.exists() and not (tmp_path / "run").exists()


# ----------------------------------------------------------------------------------------------- policies


@pytest.fixture
def truncated_policy(tmp_path: Path) -> Path:
    from test_rollout import _tiny_act

    policy = _tiny_act(tmp_path / "run")
    weights = policy / "model.safetensors"
    data = weights.read_bytes()
    weights.write_bytes(data[: len(data) // 2])
    return policy


def test_policy_loader_refuses_a_truncated_weights_file(truncated_policy: Path) -> None:
    from r2c.libero.policy import LeRobotPolicy

    with pytest.raises(R2CError, match=r"model\.safetensors is not a complete safetensors file"):
        LeRobotPolicy(truncated_policy)


def test_rollout_refuses_a_truncated_policy_before_any_output(truncated_policy: Path, tmp_path: Path) -> None:
    from r2c.libero.rollout_config import _validate, build_parser

    out = tmp_path / "results"
    args = build_parser().parse_args(["--policy", str(truncated_policy), "--conditions", "raw", "--out", str(out)])
    with pytest.raises(R2CError, match=r"model\.safetensors is not a complete safetensors file"):
        _validate(args)
    assert not out.exists()


@pytest.mark.parametrize("damage", ["header", "length", "empty"])
def test_policy_check_refuses_damaged_headers_without_torch(tmp_path: Path, damage: str) -> None:
    from r2c.libero.policy import POLICY_FILES, check_saved_policy

    for name in POLICY_FILES:
        (tmp_path / name).write_text(json.dumps({"type": "act"}))
    header = json.dumps({"w": {"dtype": "F32", "shape": [4], "data_offsets": [0, 16]}}).encode()
    body = {
        "header": len(header).to_bytes(8, "little") + header[:-3] + bytes(16),  # the JSON cut short
        "length": (10**12).to_bytes(8, "little") + header + bytes(16),  # a header longer than the file
        "empty": b"",
    }[damage]
    (tmp_path / "model.safetensors").write_bytes(body)
    with pytest.raises(R2CError, match="not a complete safetensors file"):
        check_saved_policy(tmp_path)
    (tmp_path / "model.safetensors").write_bytes(len(header).to_bytes(8, "little") + header + bytes(16))
    assert check_saved_policy(tmp_path) == tmp_path  # the whole file passes


# ----------------------------------------------------------------------------------------------- ONNX models


def _foreign_graph(path: Path, shape: list[int | str], out_shape: list[int | str] | None = None) -> Path:
    """A one-node graph with input 'input' of ``shape``, carrying the r2c metadata of the shipped image model."""
    import onnx
    from onnx import TensorProto, helper

    meta = {p.key: p.value for p in onnx.load(str(MODEL), load_external_data=False).metadata_props}
    graph = helper.make_graph(
        [helper.make_node("Identity", ["input"], ["output"])], "foreign",
        [helper.make_tensor_value_info("input", TensorProto.FLOAT, shape)],
        [helper.make_tensor_value_info("output", TensorProto.FLOAT, out_shape or shape)],
    )  # fmt: skip
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    helper.set_model_props(model, {"r2c": meta["r2c"]})
    onnx.save(model, str(path))
    return path


@pytest.mark.parametrize(
    ("shape", "message"),
    [
        (["batch", 3], "rank 2"),
        (["batch", 1, "height", "width"], "1 channels"),
        (["batch", 3, 64, 64], "fixed at 64x64"),
    ],
)
def test_restorer_refuses_a_graph_unlike_its_metadata(tmp_path: Path, shape: list, message: str) -> None:
    from r2c.runtime import Restorer

    path = _foreign_graph(tmp_path / "foreign.onnx", shape)
    with pytest.raises(R2CError, match=rf"graph input 'input' \(the image\) .*{message}.*metadata"):
        Restorer(path)


def test_restorer_refuses_a_graph_whose_output_is_not_an_image(tmp_path: Path) -> None:
    from r2c.runtime import Restorer

    path = _foreign_graph(tmp_path / "foreign.onnx", ["batch", 3, "h", "w"], ["batch", "n"])
    with pytest.raises(R2CError, match="graph output 'output'"):
        Restorer(path)


@pytest.mark.parametrize("threads", ["2", 1.5, True])
def test_restorer_refuses_threads_that_are_not_integers(threads: object) -> None:
    from r2c.runtime import Restorer

    with pytest.raises(R2CError, match="threads must be a positive integer"):
        Restorer(MODEL, threads=threads)  # type: ignore[arg-type]
    with pytest.raises(R2CError, match="inter_op_threads must be a positive integer"):
        Restorer(MODEL, inter_op_threads=threads)  # type: ignore[arg-type]


@pytest.mark.parametrize("src_size", ["ab", "12", [128, "x"], [128.5, 128], [0, 128], 128])
def test_restore_step_refuses_a_bad_src_size(src_size: object) -> None:
    pytest.importorskip("lerobot")
    from r2c.lerobot.step import R2CRestoreStep

    T = np.eye(4).tolist()
    cal = {"K_src": K.tolist(), "K_dst": K.tolist(), "T_dst_src": T, "dst_size": [128, 128]}
    with pytest.raises(R2CError, match="src_size must be \\[height, width\\]"):
        R2CRestoreStep(model=str(MODEL), calibration=cal, src_size=src_size)  # type: ignore[arg-type]


def test_export_refuses_a_text_file_as_checkpoint(tmp_path: Path, capsys) -> None:
    pytest.importorskip("torch")
    text = tmp_path / "notes.ckpt"
    text.write_text("checkpoint: the one from Tuesday\nsteps: 20\n")
    out = tmp_path / "m.onnx"
    assert main(["export", "onnx", str(text), "--out", str(out)]) == 2
    assert "cannot read checkpoint" in _one_sentence(capsys.readouterr().err)
    assert not out.exists()


# ----------------------------------------------------------------------------------------------- rollout


class _FakeRobosuite:
    """robosuite's episode clock as MujocoEnv keeps it: ``step`` refuses once ``done``."""

    def __init__(self, horizon: int) -> None:
        self.horizon, self.timestep, self.done = horizon, 0, False

    def step(self) -> None:
        if self.done:
            raise ValueError("executing action in terminated episode")
        self.timestep += 1
        self.done = self.timestep >= self.horizon


class _FakeLiberoEnv:
    def __init__(self, horizon: int) -> None:
        self.env = _FakeRobosuite(horizon)

    def set_init_state(self, state: np.ndarray) -> dict:
        return {"state": state}

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, dict]:
        self.env.step()
        return {}, 0.0, self.env.done, {}


def test_set_state_starts_the_episode_clock_again() -> None:
    from r2c.libero.env import LiberoScene

    scene = LiberoScene.__new__(LiberoScene)  # no simulator: only the episode bookkeeping is under test
    scene.env = _FakeLiberoEnv(horizon=10)
    state = np.zeros(3)
    for _ in range(5):  # one episode replayed under five conditions, 8 steps each: 40 steps past a horizon of 10
        scene.set_state(state)
        for _ in range(8):
            scene.step(np.zeros(7))
    assert scene.env.env.timestep == 8 and not scene.env.env.done


def test_pose_frame_is_the_frame_the_retry_ran_on(monkeypatch: pytest.MonkeyPatch) -> None:
    import r2c.libero.views as views
    from r2c.libero.env import RGBD
    from r2c.runtime.pose import PoseEstimate

    calls: list[int] = []

    def fake_estimate(rgb, depth, K_src, references, K_dst, reference_depths=None):  # accepts from the second try on
        calls.append(len(calls))
        ok = len(calls) > 1
        return PoseEstimate(np.eye(4), ok, 1.0 if ok else 0.0, "accepted" if ok else "refused: stub")

    monkeypatch.setattr(views, "estimate_pose", fake_estimate)
    k = np.array([[30.0, 0, 15.5], [0, 30.0, 15.5], [0, 0, 1]])
    image = np.full((32, 32, 3), 100, np.uint8)
    view = RGBD(image, np.ones((32, 32), np.float32), k, np.eye(4))
    cond = views.ViewCondition("telea-est", k, (32, 32), references=[image])
    cond.start(view, np.eye(4))  # frame 0: refused
    assert not cond.report.pose_ok and cond.report.pose_frame is None
    for _ in range(views.POSE_RETRY_FRAMES + 2):
        cond(view)
    assert len(calls) == 2  # the first frame, then the retry on frame POSE_RETRY_FRAMES
    assert cond.report.pose_ok and cond.report.pose_frame == views.POSE_RETRY_FRAMES
    assert cond.report.raw_frames == views.POSE_RETRY_FRAMES  # frames 0..4 raw, frame 5 on used the pose
