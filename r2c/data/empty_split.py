"""Why a pair store's train or val split came out empty, from its manifest (build-pairs warns, training refuses).

The split is decided per whole episode (``r2c.data.build_pairs.split_episodes``); a split ends up with no pairs
when ``--val-fraction`` is 0, when the dataset has one episode (``round(f * 1)`` is 0 for f < 0.5), or when its
episodes were left out (unreadable with ``--on-error skip``, or without frames).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

_WORD = {"train": "training", "val": "validation"}


def _episodes(n: int) -> str:
    return f"{n} episode" if n == 1 else f"{n} episodes"


def empty_split_reason(
    shards: Sequence[Mapping[str, Any]],
    skipped: Sequence[Mapping[str, Any]],
    build: Mapping[str, Any],
    split: str,
) -> tuple[str, str] | None:
    """None when ``split`` ("train" or "val") has pairs, else (what happened, what to rebuild with), both clauses.

    shards, skipped, build: the manifest's lists and build record (``r2c.data.pair_store.write_manifest``);
    a skipped record names its ``split`` (older stores' records may not).
    """
    if any(s.get("split") == split and int(s.get("count", 0)) > 0 for s in shards):
        return None
    other = "val" if split == "train" else "train"
    fraction = build.get("val_fraction")
    total = (build.get("dataset") or {}).get("total_episodes")
    with_frames = len(shards) + len(skipped)
    lost = sorted(int(r["episode_index"]) for r in skipped if r.get("split") == split)
    if lost:
        ids = ", ".join(str(e) for e in lost)
        return (
            f"its {_WORD[split]} {'episode' if len(lost) == 1 else 'episodes'} {ids} could not be read and "
            f"{'was' if len(lost) == 1 else 'were'} left out by --on-error skip (see skipped.json)",
            "a dataset whose episodes all read, or another --seed so that readable episodes go to " + split,
        )
    if split == "val" and fraction is not None and float(fraction) == 0:
        return "it was built with --val-fraction 0", "--val-fraction > 0"
    if (total if total is not None else with_frames) == 1:
        rounds = f" (--val-fraction {float(fraction):g} of 1 episode rounds to {round(float(fraction))})" if (
            fraction is not None) else ""
        return (
            f"its only episode went to {other}{rounds}, and a split takes whole episodes",
            "a dataset of at least two episodes",
        )
    reason = f"all {_episodes(len(shards))} with pairs went to {other}"
    unknown = len(skipped) - len(lost) - sum(1 for r in skipped if r.get("split") == other)
    if unknown:
        reason += f" and {_episodes(unknown)} could not be read and were left out by --on-error skip"
    if total is not None and total > with_frames:
        reason += f" ({_episodes(total - with_frames)} of the dataset have no frames)"
    return reason, "--val-fraction in (0, 1) and at least two readable episodes with frames"
