"""`r2c bench resolution SMALL LARGE`: restore at the policy's resolution, or at the camera's and resize?

A policy trained at a small observation size (LeRobot LIBERO policies at 128 or 256 pixels) gets its view from a
camera that may see more pixels. Two shift sets made by ``r2c libero shifts`` with the same arguments but
``--size`` (same scenes, cameras and references; the views must correspond) give both ways for every view:

- *at the policy's size*: :class:`r2c.runtime.RestorePipeline` on SMALL's view, as it is;
- *at the camera's size*: the pipeline on LARGE's view of the same camera, then resized to SMALL's size by
  pixel-area averaging (what ``lerobot-eval --env.camera_height/width`` does).

Both are scored against SMALL's G0, the nominal render at the policy's size (what the policy was trained on),
beside re-render + Telea both ways and LARGE's G0 resized (the ceiling: the same scene rendered at another size and
resized is not the small render). The reference of a reference-guided model is picked among the scene's references
as the LIBERO env picks it (:func:`r2c.runtime.reference.pick_reference` on the first re-render).

    r2c bench resolution SMALL LARGE [--model M.onnx] [--fallback-model F.onnx] [--family shift] [--json FILE]
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from r2c.atomic import atomic_write_json, check_output_file
from r2c.benchmarks.depth import psnr
from r2c.errors import R2CError
from r2c.evaluation.evaluate import displacement_bin, telea
from r2c.evaluation.shiftset import ShiftItem, ShiftSet
from r2c.runtime.pipeline import Calibration, RestorePipeline
from r2c.runtime.reference import pick_reference
from r2c.runtime.reproject import RUNTIME_INTERPOLATION, RUNTIME_VISIBILITY_CHECK, reproject
from r2c.runtime.restorer import Restorer

COLUMNS = ("r2c_small", "r2c_large", "telea_small", "telea_large", "g0_large")
HEADERS = ("R2C at SMALL", "R2C at LARGE, resized", "Telea at SMALL", "Telea at LARGE, resized", "G0 LARGE resized")
POSE_TOLERANCE = 1e-6  # the two sets' cameras must be the same ones


def _restore(item: ShiftItem, restorer: Restorer, fallback: Restorer | None) -> tuple[np.ndarray, np.ndarray]:
    """(restored, re-render + Telea), uint8 (H, W, 3) at the item's own size."""
    size = item.nominal_rgb.shape[:2]
    pipe = RestorePipeline(restorer, Calibration(item.K_src, item.K_dst, item.T_dst_src, size), fallback=fallback)
    if "reference" in restorer.inputs and item.references:
        first = pipe.rerender(item.shifted_rgb, item.depth)
        pipe.set_reference(item.references[pick_reference(first.image, first.valid, item.references).index])
    restored = pipe.step(item.shifted_rgb, item.depth).image
    render = reproject(item.shifted_rgb, item.depth, item.K_src, item.K_dst, item.T_dst_src, size,
                       visibility_check=RUNTIME_VISIBILITY_CHECK, interpolation=RUNTIME_INTERPOLATION)  # fmt: skip
    return restored, telea(render.image, ~render.valid)


def run(small: ShiftSet, large: ShiftSet, restorer: Restorer, fallback: Restorer | None) -> list[dict[str, Any]]:
    """Per view of ``small``: the PSNRs (dB, against its G0) of :data:`COLUMNS`."""
    by_id = {(item.scene, item.item): item for item in large}
    h, w = small.size
    shrink = lambda image: cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)  # noqa: E731
    rows = []
    for item in small:
        twin = by_id.get((item.scene, item.item))
        if twin is None:
            raise R2CError(f"the larger set has no view {item.scene}/{item.item}; make both sets with the same "
                           "arguments but --size.")  # fmt: skip
        if not np.allclose(item.T_dst_src, twin.T_dst_src, atol=POSE_TOLERANCE):
            raise R2CError(f"view {item.scene}/{item.item} has another camera in the larger set; make both sets "
                           "with the same arguments but --size.")  # fmt: skip
        r_small, t_small = _restore(item, restorer, fallback)
        r_large, t_large = _restore(twin, restorer, fallback)
        g0 = item.nominal_rgb
        rows.append({
            "scene": item.scene, "item": item.item, "displacement": displacement_bin(item.displacement),
            "r2c_small": psnr(r_small, g0), "r2c_large": psnr(shrink(r_large), g0),
            "telea_small": psnr(t_small, g0), "telea_large": psnr(shrink(t_large), g0),
            "g0_large": psnr(shrink(twin.nominal_rgb), g0),
        })  # fmt: skip
    return rows


def table(rows: Sequence[dict[str, Any]]) -> str:
    """Mean PSNR per displacement (markdown), and what the camera's size gains."""
    bins: dict[float, list[dict[str, Any]]] = defaultdict(list)
    for row in rows:
        bins[row["displacement"]].append(row)
    lines = ["| m | views | " + " | ".join(HEADERS) + " | R2C gain |", "|" + "---|" * (len(HEADERS) + 3)]
    for d in sorted(bins):
        mean = {c: float(np.mean([r[c] for r in bins[d]])) for c in COLUMNS}
        cells = " | ".join(f"{mean[c]:.2f}" for c in COLUMNS)
        lines.append(f"| {d:g} | {len(bins[d])} | {cells} | {mean['r2c_large'] - mean['r2c_small']:+.2f} |")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="r2c bench resolution", description=__doc__.split("\n\n")[0])
    parser.add_argument("small", type=Path, help="shift set at the policy's size")
    parser.add_argument("large", type=Path, help="the same shift set at the camera's size")
    parser.add_argument("--model", type=Path, default=Path("export/r2c-fast-ref-libero.onnx"))
    parser.add_argument("--fallback-model", type=Path, default=Path("export/r2c-fast-mask-libero.onnx"),
                        help="image-only model for views without a usable reference")  # fmt: skip
    parser.add_argument("--family", default="shift", help="camera family (default shift)")
    parser.add_argument("--threads", type=int, default=1, help="ONNX Runtime threads (default 1)")
    parser.add_argument("--json", type=Path, default=None, help="also write per-view figures as JSON")
    return parser


def main(argv: Sequence[str]) -> int:
    args = build_parser().parse_args(list(argv))
    check_output_file(args.json, "--json")
    small, large = ShiftSet(args.small, family=args.family), ShiftSet(args.large, family=args.family)
    for path, shiftset in ((args.small, small), (args.large, large)):
        if not len(shiftset):
            raise R2CError(f"{path} holds no views of family {args.family!r} ({shiftset.holdings()}).")
    if small.size[0] >= large.size[0] or small.size[1] >= large.size[1]:
        raise R2CError(f"{args.large} ({large.size[0]}x{large.size[1]}) must be larger than {args.small} "
                       f"({small.size[0]}x{small.size[1]}).")  # fmt: skip
    for path in (args.model, args.fallback_model):
        if not path.is_file():
            raise R2CError(f"the model {path} does not exist.")
    restorer = Restorer(args.model, threads=args.threads)
    fallback = Restorer(args.fallback_model, threads=args.threads)
    rows = run(small, large, restorer, fallback)
    print(f"{args.small} ({small.size[0]}x{small.size[1]}) against {args.large} ({large.size[0]}x{large.size[1]}), "
          f"{len(rows)} views, {args.model.name}; PSNR (dB) against the small set's G0\n")  # fmt: skip
    print(table(rows))
    if args.json:
        atomic_write_json(args.json, {"argv": list(argv), "views": rows})
    return 0
