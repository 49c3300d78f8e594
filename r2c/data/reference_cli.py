"""`r2c reference`: pick a reference frame for a live scene from a LeRobot dataset and write the reference file.

The live view is the re-render in the training camera, given either directly (``--rerender`` + ``--valid``) or as
the moved camera's RGB-D and calibration (``--rgb --depth --calibration``, re-rendered here with
:func:`r2c.runtime.reproject`). Every N-th frame of every episode of the dataset's camera is resized to the
re-render's size and scored with :func:`r2c.runtime.reference.pick_reference`; the best is written with its
provenance. Without a live view the frame closest to the per-pixel median of the sampled frames is written.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from r2c.errors import R2CError
from r2c.runtime.reference import AGREEMENT_THRESHOLD, ReferenceScorer, pick_typical, save_reference
from r2c.runtime.rgbd_files import read_depth, read_rgb

if TYPE_CHECKING:
    from r2c.data.lerobot_source import CameraInfo, LeRobotSource

# Below this agreement the best frame hardly shows the live workspace; say so (the reference may do harm).
LOW_AGREEMENT = 0.5


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="r2c reference",
        description=(
            "Pick the frame of a LeRobot dataset (the training camera) that agrees best with the live re-render's "
            "valid pixels and write it as the reference file of reference-guided restoration (a PNG and a JSON "
            "sidecar with its provenance). Without a live view, the frame closest to the per-pixel median of the "
            "sampled frames (the typical workspace) is written."
        ),
    )
    src = parser.add_argument_group("dataset (the training camera's frames)")
    src.add_argument("--root", help="local LeRobot dataset folder (with --repo-id: where the hub dataset is stored)")
    src.add_argument("--repo-id", help="LeRobot dataset id (hub id, or the id of a local dataset with --root)")
    src.add_argument(
        "--camera", help="camera key; default the first video camera that is not a wrist camera (wrist/hand/gripper)"
    )
    src.add_argument("--stride", type=int, default=5, help="score every N-th frame of each episode (default 5)")
    src.add_argument(
        "--size", type=int, nargs=2, metavar=("H", "W"),
        help="reference size (the re-render's; default: the live view's size, else the camera's own size)",
    )  # fmt: skip
    live = parser.add_argument_group("live view (optional: one of the two forms)")
    live.add_argument("--rerender", type=Path, help="re-render in the training camera, RGB PNG (holes black)")
    live.add_argument("--valid", type=Path, help="its valid mask, 8-bit PNG (non-zero = re-rendered pixel)")
    live.add_argument("--rgb", type=Path, help="the moved camera's RGB PNG")
    live.add_argument("--depth", type=Path, help="its depth: uint16 PNG in millimetres (0 = none) or float32 .npy in m")
    live.add_argument("--calibration", type=Path, help="calibration JSON (r2c.runtime.Calibration.load format)")
    out = parser.add_argument_group("output")
    out.add_argument("--out", required=True, type=Path, help="reference PNG to write (its provenance: NAME.json)")
    out.add_argument(
        "--threshold", type=float, default=AGREEMENT_THRESHOLD,
        help="8-bit colour levels under which a region agrees (default %(default)s)",
    )  # fmt: skip
    return parser


# ----- live view -----
def _read_mask(path: Path) -> np.ndarray:
    if not path.is_file():
        raise R2CError(f"--valid {path} does not exist.")
    mask = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if mask is None:
        raise R2CError(f"cannot read --valid {path}: the file is not a decodable image.")
    if mask.ndim != 2:
        raise R2CError(f"--valid {path} must be a single-channel mask, got {mask.shape[2]} channels.")
    return mask > 0


def live_view(args: argparse.Namespace) -> tuple[np.ndarray, np.ndarray, str] | None:
    """(rerender uint8 (H, W, 3), valid bool (H, W), description) of the live view, or None when none is given."""
    direct = {"--rerender": args.rerender, "--valid": args.valid}
    rgbd = {"--rgb": args.rgb, "--depth": args.depth, "--calibration": args.calibration}
    given_direct = [k for k, v in direct.items() if v is not None]
    given_rgbd = [k for k, v in rgbd.items() if v is not None]
    if given_direct and given_rgbd:
        raise R2CError("give the live view either as --rerender/--valid or as --rgb/--depth/--calibration, not both.")
    if given_direct:
        if len(given_direct) < 2:
            raise R2CError("--rerender and --valid go together: give both.")
        rerender, valid = read_rgb(args.rerender, "--rerender"), _read_mask(args.valid)
        if valid.shape != rerender.shape[:2]:
            raise R2CError(
                f"--valid is {valid.shape[0]}x{valid.shape[1]} but --rerender is "
                f"{rerender.shape[0]}x{rerender.shape[1]}."
            )
        return rerender, valid, f"re-render {args.rerender}"
    if given_rgbd:
        missing = [k for k, v in rgbd.items() if v is None]
        if missing:
            raise R2CError(f"--rgb, --depth and --calibration go together: give {', '.join(missing)} too.")
        from r2c.runtime.pipeline import Calibration
        from r2c.runtime.reproject import RUNTIME_INTERPOLATION, RUNTIME_VISIBILITY_CHECK, reproject

        cal = Calibration.load(args.calibration)
        rgb, depth = read_rgb(args.rgb, "--rgb"), read_depth(args.depth, "--depth")
        # As RestorePipeline re-renders by default, so the chosen frame is judged on what the model will get.
        result = reproject(rgb, depth, cal.K_src, cal.K_dst, cal.T_dst_src, cal.dst_size,
                           visibility_check=RUNTIME_VISIBILITY_CHECK, interpolation=RUNTIME_INTERPOLATION)
        return result.image, result.valid, f"{args.rgb} re-rendered with {args.calibration}"
    return None


# ----- dataset frames -----
def _frames(
    source: LeRobotSource, camera: CameraInfo, sampled: Sequence[tuple[int, int]], size: tuple[int, int] | None
) -> Iterator[np.ndarray]:
    """The sampled (episode, frame) frames as uint8 (H, W, 3) at ``size``, one episode read at a time."""
    from r2c.data.lerobot_source import read_frames

    by_episode: dict[int, list[int]] = {}
    for episode, frame in sampled:
        by_episode.setdefault(episode, []).append(frame)
    for episode, frames in by_episode.items():
        for _, image in read_frames(source.episode_source(episode, camera), frames, size):
            yield image


def main(argv: Sequence[str]) -> int:
    args = _parser().parse_args(list(argv))
    if args.stride < 1:
        raise R2CError(f"--stride must be a positive integer, got {args.stride}.")
    if args.size is not None and min(args.size) < 1:
        raise R2CError(f"--size must be two positive integers H W, got {args.size[0]} {args.size[1]}.")
    if args.out.suffix.lower() != ".png":
        raise R2CError(f"--out must name a .png file, got {args.out}.")
    if args.out.is_dir():
        raise R2CError(f"--out {args.out} is a folder; give a .png file name.")
    if not np.isfinite(args.threshold) or args.threshold <= 0:
        raise R2CError(f"--threshold must be a positive number of 8-bit levels, got {args.threshold}.")
    view = live_view(args)  # read before the dataset: a bad live view fails fast
    size = tuple(args.size) if args.size is not None else None
    if view is not None:
        view_size = view[0].shape[:2]
        if size is not None and size != view_size:
            raise R2CError(
                f"--size {size[0]} {size[1]} differs from the live re-render's {view_size[0]}x{view_size[1]}; "
                "a reference must be at the re-render's size (leave --size out)."
            )
        size = view_size
        scorer = ReferenceScorer(view[0], view[1], threshold=args.threshold)  # refuses a view with no valid area

    from r2c.data.lerobot_source import open_source, sample_frame_indices

    source = open_source(args.repo_id, args.root)
    camera = source.resolve_camera(args.camera)
    if size is None:
        size = (int(camera.shape[0]), int(camera.shape[1]))
    sampled = [
        (episode, frame)
        for episode in source.episode_indices
        for frame in sample_frame_indices(source.episode_length(episode), args.stride, None)
    ]
    if not sampled:
        raise R2CError(f"dataset {source.repo_id} has no frames to choose a reference from.")
    source.ensure_local([source.episode_source(e, camera) for e in sorted({e for e, _ in sampled})])

    frames = _frames(source, camera, sampled, size)
    if view is not None:
        choice = scorer.pick(frames)
        mode, how = "live-view", f"agreement with the valid pixels of the {view[2]}"
    else:
        choice = pick_typical(frames, threshold=args.threshold)
        mode, how = "typical", f"agreement with the per-pixel median of the {len(sampled)} sampled frames"
    episode, frame = sampled[choice.index]
    image = next(_frames(source, camera, [(episode, frame)], size))
    ranked = sorted(choice.scores, reverse=True)
    provenance = {
        "mode": mode,
        "dataset": source.repo_id,
        "root": str(source.root),
        "revision": source.revision,
        "camera": camera.key,
        "episode": episode,
        "frame": frame,
        "task": source.episode_task(episode),
        "score": round(choice.score, 4),
        "score_of": how,
        "threshold": args.threshold,
        "stride": args.stride,
        "candidates": len(sampled),
    }
    sidecar = save_reference(args.out, image, provenance)
    if view is None:
        print(
            "reference: no live view given (--rerender/--valid or --rgb/--depth/--calibration), so this is the "
            f"frame closest to the per-pixel median of {len(sampled)} sampled frames (the typical workspace)."
        )
    second = f", next best {ranked[1]:.3f}" if len(ranked) > 1 else ""
    print(
        f"reference: episode {episode} frame {frame} of {source.repo_id} ({camera.key}), {size[0]}x{size[1]}; "
        f"score {choice.score:.3f} ({how}; best of {len(sampled)}{second})"
    )
    if view is not None and choice.score < LOW_AGREEMENT:
        print(
            f"reference: warning: the best frame agrees on only {choice.score:.0%} of the re-render's valid area; "
            "this dataset may not show the live workspace (a wrong reference can make restoration worse)."
        )
    print(f"reference: wrote {args.out} and {sidecar}")
    return 0
