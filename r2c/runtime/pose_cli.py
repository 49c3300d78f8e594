"""``r2c pose``: the moved camera's pose. ``board`` prints a ChArUco board; ``charuco`` turns two images of it
(training camera, moved camera) into a calibration JSON for :class:`r2c.runtime.RestorePipeline`; ``estimate``
does the same without a board, from the moved camera's RGB-D and training-camera references with their depth
(files, or first frames of episodes of a LeRobot dataset)."""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from r2c.atomic import atomic_write_json, check_output_file
from r2c.errors import R2CError
from r2c.runtime.charuco import CharucoSpec, board_pixels, estimate_pose_charuco, write_board
from r2c.runtime.reproject import _check_size
from r2c.runtime.rgbd_files import read_depth, read_rgb


def _spec(args: argparse.Namespace) -> CharucoSpec:
    """The board of the flags, checked (sides, squares, dictionary) before any image is read or drawn."""
    for flag, value in (("--square-mm", args.square_mm), ("--marker-mm", args.marker_mm)):
        if not (np.isfinite(value) and value > 0):
            raise R2CError(f"{flag} must be a positive number of millimetres, got {value:g}.")
    spec = CharucoSpec(tuple(args.squares), args.square_mm / 1000.0, args.marker_mm / 1000.0, args.dictionary)
    spec.board()
    return spec


def _intrinsics(path: Path) -> tuple[list[list[float]], list[list[float]], list[int]]:
    """(K_src, K_dst, dst_size) of an intrinsics JSON, checked: 3x3 finite pinhole matrices with fx, fy > 0 and
    last row [0, 0, 1], and a size of two positive integers; anything else is one sentence naming the file."""
    try:
        cams = json.loads(path.read_text())
        k_src, k_dst, size = cams["K_src"], cams["K_dst"], cams["dst_size"]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise R2CError(f"cannot read K_src, K_dst and dst_size from {path} ({err}).") from err
    ks = []
    for name, k in (("K_src", k_src), ("K_dst", k_dst)):
        try:
            arr = np.asarray(k, dtype=np.float64)
        except (TypeError, ValueError):
            arr = np.zeros(0)
        if (
            arr.shape != (3, 3)
            or not np.all(np.isfinite(arr))
            or arr[0, 0] <= 0
            or arr[1, 1] <= 0
            or arr[1, 0] != 0
            or not np.allclose(arr[2], (0.0, 0.0, 1.0))
        ):
            raise R2CError(f"{path}: {name} must be a 3x3 pinhole matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]] of "
                           f"finite numbers with fx, fy > 0, got {k!r}.")  # fmt: skip
        ks.append(arr.tolist())
    try:
        h, w = _check_size(size)
    except R2CError:
        raise R2CError(f"{path}: dst_size must be [height, width], two positive integers, got {size!r}.") from None
    return ks[0], ks[1], [h, w]


def _board_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--squares", type=int, nargs=2, default=[7, 5], metavar=("COLS", "ROWS"))
    p.add_argument("--square-mm", type=float, default=40.0, help="side of a chessboard square (default 40 mm)")
    p.add_argument("--marker-mm", type=float, default=30.0, help="side of an ArUco marker (default 30 mm)")
    p.add_argument("--dictionary", default="DICT_5X5_100", help="OpenCV ArUco dictionary (default DICT_5X5_100)")


def _dataset_references(
    root: Path, episodes: Sequence[int], frame: int, camera: str | None
) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray | None]:
    """(RGB uint8 (H, W, 3), depth float32 (H, W) metres, intrinsics (3, 3) or None) of frame ``frame`` of each
    of ``episodes`` of the LeRobot dataset at ``root`` (the toolkit's dataset reader; camera default: the
    dataset's external camera)."""
    from r2c.data.lerobot_source import open_source, read_frames, read_intrinsics
    from r2c.data.lerobot_source import read_depth as read_episode_depth
    from r2c.data.reference_frames import EXTERNAL_CAMERA

    if not (root / "meta" / "info.json").is_file():
        raise R2CError(f"--dataset {root} is not a LeRobot dataset (no meta/info.json).")
    dataset = open_source(None, root)
    cam = dataset.resolve_camera(camera or EXTERNAL_CAMERA)
    if dataset.depth_for(cam.key) is None:
        raise R2CError(f"camera {cam.key} of {root} has no depth; the geometric pose needs the references' depth.")
    known = set(dataset.episode_indices)
    rgbs, depths, ks = [], [], []
    for episode in episodes:
        if episode not in known:
            raise R2CError(f"--episodes: {root} has no episode {episode} (it has {len(known)}).")
        if not 0 <= frame < dataset.episode_length(episode):
            raise R2CError(f"--frame {frame} is outside episode {episode} ({dataset.episode_length(episode)} frames).")
        src = dataset.episode_source(episode, cam, with_depth=True)
        rgbs += [image for _, image in read_frames(src, [frame], None)]
        depths.append(read_episode_depth(src, [frame], rgbs[-1].shape[:2])[0].astype(np.float32))
        if src.intrinsics_key is not None:
            ks.append(read_intrinsics(src, [frame])[0])
    return rgbs, depths, (ks[0] if ks else None)


def _estimate(args: argparse.Namespace) -> int:
    """``r2c pose estimate``: markerless pose -> calibration JSON, or one sentence and exit 2 when refused."""
    from r2c.runtime.pose import estimate_pose

    check_output_file(args.out)
    k_src, k_dst, size = _intrinsics(args.intrinsics) if args.intrinsics is not None else (None, None, None)
    rgb = read_rgb(args.rgb, "--rgb")
    depth = read_depth(args.depth, "--depth")
    if depth.shape != rgb.shape[:2]:
        raise R2CError(f"--depth is {depth.shape[0]}x{depth.shape[1]} but --rgb is {rgb.shape[0]}x{rgb.shape[1]}; "
                       "give the depth aligned with the image.")  # fmt: skip
    if args.dataset is not None:
        if args.references or args.reference_depths:
            raise R2CError("give the references either as files (--references, --reference-depths) or as --dataset.")
        refs, ref_depths, k_data = _dataset_references(args.dataset, args.episodes, args.frame, args.camera)
        if k_dst is None and k_data is not None:
            k_dst = k_data.tolist()
    else:
        if not args.references:
            raise R2CError("give the training camera's references: --references with --reference-depths, or --dataset.")
        if len(args.reference_depths or []) != len(args.references):
            raise R2CError(f"--reference-depths must name one depth per reference ({len(args.references)}), got "
                           f"{len(args.reference_depths or [])}.")  # fmt: skip
        refs = [read_rgb(p, "reference") for p in args.references]
        ref_depths = [read_depth(p, "reference depth") for p in args.reference_depths]
    if k_src is None or k_dst is None:
        raise R2CError("give --intrinsics (K_src, K_dst, dst_size), or a --dataset that records the intrinsics.")
    size = size or list(refs[0].shape[:2])
    est = estimate_pose(rgb, depth, k_src, refs, k_dst, reference_depths=ref_depths)
    if not est.ok:
        detail = est.reason.removeprefix("refused: ").rstrip(".")
        raise R2CError(f"the pose was refused ({detail}); no calibration written.")
    print(est.reason)
    atomic_write_json(args.out, {"K_src": k_src, "K_dst": k_dst, "T_dst_src": est.T_dst_src.tolist(),
                                 "dst_size": size, "confidence": est.confidence, "reason": est.reason})  # fmt: skip
    print(f"wrote {args.out}")
    return 0


def main(argv: Sequence[str]) -> int:
    parser = argparse.ArgumentParser(prog="r2c pose", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    board = sub.add_parser("board", help="write a ChArUco board to scale as PNG or PDF")
    board.add_argument("--out", type=Path, required=True, help="board.png or board.pdf")
    board.add_argument("--dpi", type=int, default=300)
    _board_options(board)
    ch = sub.add_parser("charuco", help="T_dst_src from the board seen by the training and the moved camera")
    ch.add_argument("--nominal", type=Path, required=True, help="image of the board from the training camera")
    ch.add_argument("--moved", type=Path, required=True, help="image of the board from the moved camera")
    ch.add_argument(
        "--intrinsics", type=Path, required=True, help='JSON with "K_src" and "K_dst" (3x3 lists) and "dst_size" [H, W]'
    )
    ch.add_argument("--out", type=Path, required=True, help="calibration JSON to write (Calibration.load reads it)")
    _board_options(ch)
    es = sub.add_parser("estimate", help="T_dst_src without a board: moved RGB-D against references with depth")
    es.add_argument("--rgb", type=Path, required=True, help="the moved camera's RGB image")
    es.add_argument(
        "--depth",
        type=Path,
        required=True,
        help="its depth, aligned: uint16 PNG in millimetres (0 = none) or a float .npy in metres",
    )
    es.add_argument("--references", type=Path, nargs="+", default=None, help="training-camera RGB images")
    es.add_argument("--reference-depths", type=Path, nargs="+", default=None, help="their depths (same formats)")
    es.add_argument("--dataset", type=Path, default=None, help="or: a local LeRobot dataset recorded at the training "
                    "camera with depth; its episodes' frames are the references")  # fmt: skip
    es.add_argument("--episodes", type=int, nargs="+", default=[0, 1], help="episodes of --dataset (default 0 1)")
    es.add_argument("--frame", type=int, default=0, help="frame of each episode (default 0)")
    es.add_argument("--camera", default=None, help="camera key of --dataset (default observation.images.agentview)")
    es.add_argument(
        "--intrinsics",
        type=Path,
        default=None,
        help='JSON with "K_src", "K_dst" (3x3 lists) and "dst_size" [H, W] (K_dst may come from --dataset)',
    )
    es.add_argument("--out", type=Path, required=True, help="calibration JSON to write (Calibration.load reads it)")
    args = parser.parse_args(list(argv))
    if args.command == "estimate":
        return _estimate(args)
    spec = _spec(args)
    if args.command == "board":
        board_pixels(spec, args.dpi)  # a zero, negative or absurd --dpi is one sentence, not an OpenCV error
    # Before the work: a read-only or full disk is one sentence now, not a traceback after the result printed.
    check_output_file(args.out)
    if args.command == "board":
        write_board(args.out, spec, dpi=args.dpi)
        print(
            f"wrote {args.out}: {spec.squares[0]}x{spec.squares[1]} squares of {args.square_mm:g} mm, "
            f"{spec.dictionary}; print at 100 % and measure a square"
        )
        return 0
    k_src, k_dst, size = _intrinsics(args.intrinsics)
    moved, nominal = read_rgb(args.moved, "--moved"), read_rgb(args.nominal, "--nominal")
    est = estimate_pose_charuco(moved, k_src, nominal, k_dst, spec)
    if not est.ok:  # a refusal is the user's to fix (board not seen, blurred): one sentence on stderr, exit 2
        detail = est.reason.removeprefix("refused: ").rstrip(".")
        raise R2CError(f"the ChArUco pose was refused ({detail}); no calibration written.")
    print(est.reason)
    atomic_write_json(args.out, {"K_src": k_src, "K_dst": k_dst, "T_dst_src": est.T_dst_src.tolist(), "dst_size": size})
    print(f"wrote {args.out}")
    return 0
