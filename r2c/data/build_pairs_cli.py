"""`r2c build-pairs`: the command line of :mod:`r2c.data.build_pairs`."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from r2c.data.build_pairs import DEGRADATIONS, BuildConfig, BuildReport, build_pairs
from r2c.data.degrade_geometric import GeometricConfig
from r2c.data.photometric import PhotometricConfig
from r2c.data.references import ReferenceConfig
from r2c.errors import R2CError
from r2c.runtime.reproject import INTERPOLATIONS

# The bundled example dataset, found next to the package (an editable install from the repository).
DEFAULT_ROOT = str(Path(__file__).resolve().parents[2] / "datasets" / "examples" / "libero-mini")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="r2c build-pairs",
        description=(
            "Build degraded/target training pairs from the frames of a LeRobot dataset: each frame G0 gets a "
            "degraded twin (forward-splat projective warp with cracks and black uncovered regions, short gaps "
            "near contours, sparse missing-pixel clusters) and its missing mask. The store is resumable: rerun "
            "the same command after an interruption."
        ),
    )
    src = parser.add_argument_group("dataset")
    src.add_argument("--repo-id", help="LeRobot dataset id (hub id, or the id of a local dataset with --root)")
    src.add_argument(
        "--root",
        help="local LeRobot dataset folder (with --repo-id: where the hub dataset is stored); default: the bundled "
        "example datasets/examples/libero-mini when --repo-id is not given",
    )
    src.add_argument(
        "--camera", help="camera key; default the first video camera that is not a wrist camera (wrist/hand/gripper)"
    )
    src.add_argument("--stride", type=int, default=1, help="take every N-th frame of each episode (default 1)")
    src.add_argument("--max-frames", type=int, help="at most N frames per episode, spread evenly over it")
    src.add_argument("--size", type=int, nargs=2, metavar=("H", "W"), help="resize frames to H x W (default: native)")
    deg = parser.add_argument_group("degradation")
    deg.add_argument(
        "--severity",
        type=float,
        nargs=2,
        metavar=("LO", "HI"),
        default=(0.1, 1.0),
        help="per-frame severity drawn uniformly from [LO, HI] within [0, 1] (default 0.1 1.0)",
    )
    deg.add_argument(
        "--degradation",
        choices=DEGRADATIONS,
        default="auto",
        help="appendix: depth-free warp + gaps + clusters; geometric: double reprojection through a virtual "
        "camera (needs depth and intrinsics); mix: a per-pair choice between the two; auto (default): mix where "
        "the camera has depth and intrinsics, else appendix",
    )
    deg.add_argument(
        "--photometric", type=float, default=PhotometricConfig.probability, metavar="P",
        help="share of damaged pairs whose valid pixels get a moved camera's exposure, white balance, gamma, blur "
        "and noise (default %(default)s; 0 disables)",
    )  # fmt: skip
    deg.add_argument(
        "--keep-target-pixels", action="store_true",
        help="geometric pairs: copy the target into the surviving pixels instead of keeping the round trip's "
        "resampled values (the 0.1.0 pairs; for ablations)",
    )  # fmt: skip
    deg.add_argument(
        "--interpolation", choices=INTERPOLATIONS, default=GeometricConfig.interpolation,
        help="geometric pairs: colour of the round trip's pixels, read at sub-pixel positions (bilinear, as "
        "RestorePipeline renders) or the splat's own (nearest; default %(default)s, the stores built so far)",
    )  # fmt: skip
    deg.add_argument(
        "--view-shading", type=float, default=GeometricConfig.view_shading, metavar="P",
        help="geometric pairs: share of damaged pairs whose valid pixels get the brightness change the virtual "
        "camera's move implies for each surface (a light at the camera over ambient light, plus a smooth "
        "residual; default %(default)s)",
    )  # fmt: skip
    deg.add_argument(
        "--visibility-check", action="store_true",
        help="geometric pairs: the round trip's return pass drops the pixels a surface the virtual camera never saw "
        "may hide, as RestorePipeline's re-render does (off by default: the stores built before it)",
    )  # fmt: skip
    deg.add_argument("--seed", type=int, default=0, help="seed of the split and of every pair's degradation")
    posed = parser.add_argument_group(
        "posed views (pairs whose input is RestorePipeline's own re-render; see docs/build-pairs.md)"
    )
    posed.add_argument(
        "--shift-set", type=Path, metavar="DIR",
        help="a camera-shift set of r2c libero shifts: each shifted RGB-D view re-rendered into the nominal camera, "
        "target the nominal view (instead of --repo-id/--root)",
    )  # fmt: skip
    posed.add_argument(
        "--sweep", action="store_true",
        help="the dataset (--root/--repo-id) is a moving RGB-D camera over a static scene with a pose per frame "
        "(observation.camera.<name>.pose): frame i re-rendered into frame j's camera, target frame j",
    )  # fmt: skip
    posed.add_argument(
        "--frame-gap", type=int, nargs=2, metavar=("LO", "HI"), default=(5, 30),
        help="--sweep: frames between a pair's source and target, drawn per pair (default 5 30)",
    )  # fmt: skip
    posed.add_argument(
        "--depth-cleaning", choices=("auto", "on", "off"), default="auto",
        help="clean the source depth as RestorePipeline(depth_cleaning=DepthCleanConfig()) does; auto (default): "
        "on for --sweep (real sensors), off for --shift-set (simulator depth)",
    )  # fmt: skip
    ref = parser.add_argument_group("references (reference-guided R2C)")
    ref.add_argument(
        "--reference-shares", type=float, nargs=3, metavar=("SAME", "UNRELATED", "NONE"),
        default=(ReferenceConfig.same_scene, ReferenceConfig.unrelated, ReferenceConfig.none),
        help="shares of pairs whose reference is a frame of another episode of the same scene, of an unrelated "
        "scene, or none (default 0.7 0.15 0.15)",
    )  # fmt: skip
    ref.add_argument(
        "--reference-groups", type=Path, metavar="FILE",
        help="JSON list of episode lists that show the same scene (default: episodes with the same task text)",
    )  # fmt: skip
    ref.add_argument("--no-references", action="store_true", help="make pairs without reference frames")
    out = parser.add_argument_group("output")
    out.add_argument("--out", required=True, type=Path, help="pair store folder (created; reruns resume it)")
    out.add_argument("--val-fraction", type=float, default=0.1, help="share of whole episodes put in val (0.1)")
    run = parser.add_argument_group("execution")
    run.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    run.add_argument(
        "--on-error",
        choices=("fail", "skip"),
        default="fail",
        help="an unreadable episode stops the build (fail) or is recorded in skipped.json and left out (skip)",
    )
    run.add_argument("--num-shards", type=int, default=1, help="job arrays: number of machines building one --out")
    run.add_argument("--shard-index", type=int, default=0, help="job arrays: this machine's index in [0, K)")
    return parser


def read_reference_groups(path: Path) -> dict[int, str]:
    """``{episode: group label}`` from a JSON list of episode-index lists (each list = one scene)."""
    try:
        groups = json.loads(path.read_text())
        if not isinstance(groups, list) or not all(isinstance(g, list) for g in groups):
            raise ValueError("expected a list of lists of episode indices")
        labels: dict[int, str] = {}
        for i, group in enumerate(groups):
            for episode in group:
                if int(episode) in labels:
                    raise ValueError(f"episode {int(episode)} is in two groups")
                labels[int(episode)] = f"group-{i}"
    except (OSError, ValueError, TypeError) as err:
        raise R2CError(f"cannot read --reference-groups {path}: {err}.") from None
    return labels


def main(argv: Sequence[str]) -> int:
    args = _parser().parse_args(list(argv))
    if args.shift_set is not None or args.sweep:
        return _posed_main(args)
    root = args.root if (args.root is not None or args.repo_id is not None) else DEFAULT_ROOT
    config = BuildConfig(
        out=args.out,
        repo_id=args.repo_id,
        root=root,
        camera=args.camera,
        stride=args.stride,
        max_frames=args.max_frames,
        size=tuple(args.size) if args.size else None,
        severity=(float(args.severity[0]), float(args.severity[1])),
        val_fraction=args.val_fraction,
        seed=args.seed,
        workers=args.workers,
        on_error=args.on_error,
        num_shards=args.num_shards,
        shard_index=args.shard_index,
        degradation=args.degradation,
        geometric=GeometricConfig(
            keep_resampling=not args.keep_target_pixels,
            interpolation=args.interpolation,
            view_shading=args.view_shading,
            visibility_check=args.visibility_check,
        ),
        photometric=replace(PhotometricConfig(), probability=args.photometric),
        references=ReferenceConfig(not args.no_references, *(float(v) for v in args.reference_shares)),
        reference_groups=read_reference_groups(args.reference_groups) if args.reference_groups else None,
        progress=True,  # tqdm on stderr; TQDM_DISABLE=1 turns it off
    )
    report = build_pairs(config)
    _print_report(report)
    return 0


def _print_report(report: BuildReport) -> None:
    rate = f" ({report.frames_per_s:.1f} frames/s of work)" if report.frames else ""
    print(
        f"build-pairs: {len(report.built)} shards built, {len(report.reused)} already done, "
        f"{len(report.skipped)} skipped; {report.frames} frames{rate}, {report.seconds:.1f} s in all"
    )
    for record in report.skipped:
        print(f"build-pairs: skipped episode {record['episode_index']}: {record['file']} ({record['reason']})")
    if report.complete:
        print(f"build-pairs: store complete: {report.num_pairs} pairs in {report.out} (preview: preview.png)")
    else:
        print(
            f"build-pairs: {report.missing_episodes} episodes are not built yet (other --shard-index runs); "
            "the run that completes the last one writes manifest.json."
        )


def _posed_main(args: argparse.Namespace) -> int:
    """`r2c build-pairs --shift-set DIR` / `--sweep`: the posed-view builder (r2c.data.posed_build)."""
    from r2c.data.posed_build import PosedConfig, build_posed_pairs

    if args.shift_set is not None and (args.sweep or args.repo_id is not None or args.root is not None):
        raise R2CError("--shift-set is a source of its own; give it without --sweep, --repo-id and --root.")
    if args.num_shards != 1:
        raise R2CError("posed-view builds (--shift-set, --sweep) run on one machine; leave out --num-shards.")
    config = PosedConfig(
        out=args.out,
        source="shift-set" if args.shift_set is not None else "sweep",
        shift_set=args.shift_set,
        repo_id=args.repo_id,
        root=args.root,
        camera=args.camera,
        stride=args.stride,
        max_frames=args.max_frames,
        size=tuple(args.size) if args.size else None,
        val_fraction=args.val_fraction,
        seed=args.seed,
        workers=args.workers,
        on_error=args.on_error,
        frame_gap=(int(args.frame_gap[0]), int(args.frame_gap[1])),
        depth_cleaning=args.depth_cleaning,
        references=ReferenceConfig(not args.no_references, *(float(v) for v in args.reference_shares)),
        reference_groups=read_reference_groups(args.reference_groups) if args.reference_groups else None,
    )
    if args.shift_set is not None and args.camera is not None:
        raise R2CError("--camera does not apply to --shift-set (a shift set holds the agentview camera only).")
    _print_report(build_posed_pairs(config))
    return 0


if __name__ == "__main__":  # pragma: no cover
    try:
        sys.exit(main(sys.argv[1:]))
    except R2CError as err:
        print(f"r2c build-pairs: error: {err}", file=sys.stderr)
        sys.exit(2)
