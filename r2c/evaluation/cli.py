"""`r2c eval SHIFTSET --model FILE.onnx`: restoration quality against the nominal view, per displacement."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from r2c.atomic import check_output_folder, replaced_folder, writing
from r2c.errors import R2CError

if TYPE_CHECKING:
    from r2c.evaluation.shiftset import ShiftSet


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
    parser.add_argument(
        "--fallback-model", type=Path, default=None,
        help="image-only ONNX model that restores the views a reference-guided --model gets no usable reference "
        "for (as RestorePipeline(fallback=...) does)",
    )  # fmt: skip
    parser.add_argument(
        "--no-visibility-check", action="store_true",
        help="re-render with the plain z-buffer (the 0.1.0 behaviour) instead of dropping the pixels an unseen "
        "surface may hide, as RestorePipeline does by default",
    )  # fmt: skip
    parser.add_argument(
        "--interpolation", choices=("bilinear", "nearest"), default="bilinear",
        help="colour of the re-rendered pixels: bilinear at each surface point's sub-pixel position in the moved "
        "view (RestorePipeline's default) or nearest, the splat's own (the 0.1.0 behaviour)",
    )  # fmt: skip
    parser.add_argument(
        "--no-shading-correction", action="store_true",
        help="give a reference-guided model the re-render as it is, without the reference's shading on its valid "
        "pixels, which RestorePipeline applies by default (since 0.2.0)",
    )  # fmt: skip
    parser.add_argument(
        "--keep-valid-below", type=float, default=None, metavar="SHARE",
        help="an image-only restoration of a view with fewer missing pixels than this share keeps the re-render's "
        "valid pixels (default: RestorePipeline's, r2c.runtime.keep_valid.KEEP_VALID_BELOW = 0.1; 0 = the model's "
        "output as it is, the 0.1.0 behaviour)",
    )  # fmt: skip
    parser.add_argument(
        "--no-table", action="store_true",
        help="do not print summary.md (it is still written); for callers that print their own summary",
    )  # fmt: skip
    return parser


def _no_views(shiftset: ShiftSet, path: Path, family: str | None, displacements: list[float] | None) -> R2CError:
    """The sentence for filters that leave nothing: what was asked for, and what the set does hold."""
    if family is None and displacements is None:
        return R2CError(f"the camera-shift set {path} holds no views.")
    if family is not None and family not in {str(it["family"]) for it in shiftset.manifest["items"]}:
        return R2CError(f"the camera-shift set {path} has no family '{family}'; it holds {shiftset.holdings()}.")
    asked = ", ".join(f"{d:g}" for d in displacements or [])
    which = f"{family} views" if family is not None else "views"
    return R2CError(
        f"the camera-shift set {path} holds no {which} at {asked} m (--displacements matches within 1 mm); "
        f"it holds {shiftset.holdings(family)}."
    )


def _check_out(out: Path) -> None:
    """Refuse, before any work, an --out that cannot be a folder or that holds anything but eval results (the
    results replace the whole folder)."""
    from r2c.evaluation.evaluate import RESULT_NAMES

    check_output_folder(out)
    if out.is_dir():
        # Hidden entries count too (a .git/ of the user's): the swap would delete them with the old results.
        foreign = sorted(p.name for p in out.iterdir() if p.name not in RESULT_NAMES)
        if foreign:
            raise R2CError(
                f"--out {out} holds files that are not eval results ({', '.join(foreign[:3])}); the results "
                "replace the whole folder, so choose an empty or new folder or an earlier eval's --out."
            )


def main(argv: Sequence[str]) -> int:
    args = build_parser().parse_args(list(argv))
    if args.grids < 0:
        raise R2CError(f"--grids is a number of example grids per displacement, 0 or more, got {args.grids}.")
    if args.threads is not None and args.threads < 1:
        raise R2CError(f"--threads must be a positive integer, got {args.threads}.")
    if args.keep_valid_below is not None and not 0.0 <= args.keep_valid_below <= 1.0:
        raise R2CError(f"--keep-valid-below is a share of pixels in [0, 1], got {args.keep_valid_below}.")
    out = args.out or Path("outputs") / "eval" / args.shiftset.name
    _check_out(out)
    from r2c.evaluation.evaluate import evaluate, write_reports
    from r2c.evaluation.shiftset import ShiftSet
    from r2c.runtime.keep_valid import KEEP_VALID_BELOW
    from r2c.runtime.restorer import Restorer
    from r2c.runtime.shading import DEFAULT_SHADING

    keep_below = KEEP_VALID_BELOW if args.keep_valid_below is None else args.keep_valid_below
    shiftset = ShiftSet(args.shiftset, family=args.family, displacements=args.displacements)
    if len(shiftset) == 0:
        raise _no_views(shiftset, args.shiftset, args.family, args.displacements)
    shiftset.check_reference_sizes()  # before the work and its progress bar: one sentence on stderr
    restorer = Restorer(args.model, threads=args.threads) if args.model is not None else None
    fallback = None
    if args.fallback_model is not None:
        fallback = Restorer(args.fallback_model, threads=args.threads)
        if "reference" in fallback.inputs or restorer is None or "reference" not in restorer.inputs:
            raise R2CError("--fallback-model must be an image-only model beside a reference-guided --model.")
    # Written into a fresh sibling folder that replaces --out only when everything is written: a failed run
    # leaves the previous results whole, never a mix of two runs.
    # A full or read-only disk is one sentence naming --out (not the staging folder the system error names).
    with writing(out), replaced_folder(out) as staging:
        rows = evaluate(shiftset, restorer, staging, grids_per_group=args.grids, fallback=fallback,
                        visibility_check=not args.no_visibility_check, interpolation=args.interpolation,
                        shading=None if args.no_shading_correction else DEFAULT_SHADING,
                        keep_valid_below=keep_below)
        write_reports(rows, staging)
    if not args.no_table:
        print((out / "summary.md").read_text())
    print(f"wrote {out}/views.csv, summary.csv, summary.md, metrics.png and grids/")
    return 0
