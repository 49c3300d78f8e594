"""``r2c pose``: the moved camera's pose. ``board`` prints a ChArUco board; ``charuco`` turns two images of it
(training camera, moved camera) into a calibration JSON for :class:`r2c.runtime.RestorePipeline`."""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from r2c.atomic import atomic_write_json, check_output_file
from r2c.errors import R2CError
from r2c.runtime.charuco import CharucoSpec, board_pixels, estimate_pose_charuco, write_board
from r2c.runtime.reproject import _check_size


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
        if (arr.shape != (3, 3) or not np.all(np.isfinite(arr)) or arr[0, 0] <= 0 or arr[1, 1] <= 0
                or arr[1, 0] != 0 or not np.allclose(arr[2], (0.0, 0.0, 1.0))):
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


def _read(path: Path) -> object:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise R2CError(f"cannot read image {path}.")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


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
    ch.add_argument("--intrinsics", type=Path, required=True,
                    help='JSON with "K_src" and "K_dst" (3x3 lists) and "dst_size" [H, W]')
    ch.add_argument("--out", type=Path, required=True, help="calibration JSON to write (Calibration.load reads it)")
    _board_options(ch)
    args = parser.parse_args(list(argv))
    spec = _spec(args)
    if args.command == "board":
        board_pixels(spec, args.dpi)  # a zero, negative or absurd --dpi is one sentence, not an OpenCV error
    # Before the work: a read-only or full disk is one sentence now, not a traceback after the result printed.
    check_output_file(args.out)
    if args.command == "board":
        write_board(args.out, spec, dpi=args.dpi)
        print(f"wrote {args.out}: {spec.squares[0]}x{spec.squares[1]} squares of {args.square_mm:g} mm, "
              f"{spec.dictionary}; print at 100 % and measure a square")
        return 0
    k_src, k_dst, size = _intrinsics(args.intrinsics)
    est = estimate_pose_charuco(_read(args.moved), k_src, _read(args.nominal), k_dst, spec)
    if not est.ok:  # a refusal is the user's to fix (board not seen, blurred): one sentence on stderr, exit 2
        detail = est.reason.removeprefix("refused: ").rstrip(".")
        raise R2CError(f"the ChArUco pose was refused ({detail}); no calibration written.")
    print(est.reason)
    atomic_write_json(args.out, {"K_src": k_src, "K_dst": k_dst, "T_dst_src": est.T_dst_src.tolist(),
                                 "dst_size": size})
    print(f"wrote {args.out}")
    return 0
