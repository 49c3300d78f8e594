"""Reference frames for reference-guided pairs: which nominal-view frame each pair is shown as its prior.

At run time a reference is a frame of the training camera taken at another moment in the same workspace (the
training dataset was recorded by that camera), so objects and the arm are elsewhere. A pair imitates that: its
reference is a frame of ANOTHER episode of the same scene (same task in the LeRobot metadata, or a group of
episodes the user names), at a random time. A share of pairs gets a reference of an unrelated scene or none, so
the model learns when to ignore it. Every choice is a pure function of (seed, episode, frame).
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

from r2c.data.degrade import pair_rng

STREAM_REFERENCE = 3  # RNG stream of the reference choice (see r2c.data.shard_builder)
KINDS = ("same-scene", "unrelated", "none")


@dataclass(frozen=True)
class ReferenceConfig:
    """Shares of the reference kinds (they must sum to 1); ``enabled`` False makes pairs without references."""

    enabled: bool = True
    same_scene: float = 0.7
    unrelated: float = 0.15
    none: float = 0.15

    def validate(self) -> None:
        shares = (self.same_scene, self.unrelated, self.none)
        if min(shares) < 0 or abs(sum(shares) - 1.0) > 1e-6:
            raise ValueError("reference shares must be non-negative and sum to 1")


@dataclass(frozen=True)
class ReferencePick:
    """The reference of one pair: ``kind`` among KINDS, and the (episode, frame) it comes from (None for none).

    ``requested`` is the kind drawn; it differs from ``kind`` when the dataset had no such episode (an episode
    with no other episode of its scene gets an unrelated reference, a dataset of one scene gets none).
    """

    kind: str
    episode_index: int | None
    frame_index: int | None
    requested: str

    def record(self) -> dict[str, Any]:
        return asdict(self)


def scene_groups(episode_scenes: Mapping[int, str]) -> dict[str, list[int]]:
    """Episodes per scene label, sorted, from ``{episode_index: scene label}`` (label = task text or group)."""
    groups: dict[str, list[int]] = {}
    for episode in sorted(episode_scenes):
        groups.setdefault(episode_scenes[episode], []).append(int(episode))
    return groups


def draw_reference(
    seed: int,
    episode_index: int,
    frame_index: int,
    episode_scenes: Mapping[int, str],
    episode_lengths: Mapping[int, int],
    config: ReferenceConfig,
    pool: Collection[int] | None = None,
) -> ReferencePick:
    """Draw the reference of pair (episode, frame).

    episode_scenes: scene label of every usable episode (the pair's own and the candidates); episode_lengths:
    their frame counts. pool: the episodes a reference may come from (``r2c build-pairs`` passes the training
    episodes, so that no pair, least of all a training pair, is shown a frame of a validation episode); None =
    every episode of ``episode_scenes``. The drawn kind falls back (same-scene -> unrelated -> none) when no
    candidate of that kind exists.
    """
    rng = pair_rng(seed, episode_index, frame_index, STREAM_REFERENCE)
    u = float(rng.random())
    requested = "same-scene" if u < config.same_scene else "unrelated" if u < config.same_scene + config.unrelated \
        else "none"
    scene = episode_scenes.get(episode_index)
    candidates = sorted(episode_scenes if pool is None else set(pool) & set(episode_scenes))
    same = [e for e in candidates if episode_scenes[e] == scene and e != episode_index]
    other = [e for e in candidates if episode_scenes[e] != scene]
    kind = requested
    if kind == "same-scene" and not same:
        kind = "unrelated"
    if kind == "unrelated" and not other:
        kind = "none"
    if kind == "none":
        return ReferencePick("none", None, None, requested)
    pool: Sequence[int] = same if kind == "same-scene" else other
    episode = int(pool[int(rng.integers(len(pool)))])
    frame = int(rng.integers(max(1, int(episode_lengths[episode]))))
    return ReferencePick(kind, episode, frame, requested)


def config_record(config: ReferenceConfig) -> dict[str, Any]:
    """The configuration as a JSON-serialisable dict."""
    return asdict(config)
