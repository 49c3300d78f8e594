"""``r2c pose``: the moved camera's pose. ``board`` prints a ChArUco board; ``charuco`` turns two images of it
(training camera, moved camera) into a calibration JSON for :class:`r2c.runtime.RestorePipeline`."""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

import cv2

from r2c.atomic import atomic_write_json, check_output_file
from r2c.errors import R2CError
from r2c.runtime.charuco import CharucoSpec, estimate_pose_charuco, write_board


def _spec(args: argparse.Namespace) -> CharucoSpec:
    return CharucoSpec(tuple(args.squares), args.square_mm / 1000.0, args.marker_mm / 1000.0, args.dictionary)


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
    # Before the work: a read-only or full disk is one sentence now, not a traceback after the result printed.
    check_output_file(args.out)
    if args.command == "board":
        write_board(args.out, spec, dpi=args.dpi)
        print(f"wrote {args.out}: {spec.squares[0]}x{spec.squares[1]} squares of {args.square_mm:g} mm, "
              f"{spec.dictionary}; print at 100 % and measure a square")
        return 0
    try:
        cams = json.loads(args.intrinsics.read_text())
        k_src, k_dst, size = cams["K_src"], cams["K_dst"], cams["dst_size"]
    except (OSError, ValueError, KeyError) as err:
        raise R2CError(f"cannot read K_src, K_dst and dst_size from {args.intrinsics} ({err}).") from err
    est = estimate_pose_charuco(_read(args.moved), k_src, _read(args.nominal), k_dst, spec)
    print(est.reason)
    if not est.ok:
        return 1
    atomic_write_json(args.out, {"K_src": k_src, "K_dst": k_dst, "T_dst_src": est.T_dst_src.tolist(),
                                 "dst_size": list(size)})
    print(f"wrote {args.out}")
    return 0
