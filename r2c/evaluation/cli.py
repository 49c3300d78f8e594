"""`r2c eval SHIFTSET --model FILE.onnx`: restoration quality against the nominal view, per displacement."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from r2c.errors import R2CError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="r2c eval",
        description="Evaluate the raw shifted view, the re-render, Telea inpainting, ref-fill (holes copied from "
        "the scene's reference frame, when the set has references) and R2C (a reference-guided model also with "
        "an unrelated reference and with none) against G0 on a camera-shift set (made by 'r2c libero shifts'). "
        "Writes views.csv, summary.csv, summary.md, "
        "metrics.png and example grids.",
    )
    parser.add_argument("shiftset", type=Path, help="camera-shift set folder")
    parser.add_argument("--model", type=Path, default=None, help="R2C ONNX model (omit for the classical baselines)")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default outputs/eval/<set name>)")
    parser.add_argument("--threads", type=int, default=None, help="ONNX Runtime intra-op threads")
    parser.add_argument("--family", default=None, help="only this family (shift, orbit, distance, yawpitch)")
    parser.add_argument("--displacements", type=float, nargs="+", default=None, help="only these displacements (m)")
    parser.add_argument("--grids", type=int, default=1, help="example grids per displacement")
    return parser


def main(argv: Sequence[str]) -> int:
    args = build_parser().parse_args(list(argv))
    from r2c.evaluation.evaluate import evaluate, write_reports
    from r2c.evaluation.shiftset import ShiftSet
    from r2c.runtime.restorer import Restorer

    shiftset = ShiftSet(args.shiftset, family=args.family, displacements=args.displacements)
    if len(shiftset) == 0:
        raise R2CError(f"the camera-shift set {args.shiftset} holds no views.")
    if args.model is not None and not args.model.is_file():
        raise R2CError(f"model file {args.model} does not exist.")
    restorer = Restorer(args.model, threads=args.threads) if args.model is not None else None
    out = args.out or Path("outputs") / "eval" / args.shiftset.name
    rows = evaluate(shiftset, restorer, out, grids_per_group=args.grids)
    write_reports(rows, out)
    print((out / "summary.md").read_text())
    print(f"wrote {out}/views.csv, summary.csv, summary.md, metrics.png and grids/")
    return 0
