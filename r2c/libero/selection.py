"""Which LIBERO scenes a tool uses: the suite / task / initial-state flags shared by `r2c libero record` and
`r2c libero shifts`, their validation, and the seeded episode plan."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from r2c.errors import R2CError
from r2c.libero.env import ALLOWED_SUITES, check_suite, num_tasks

NUM_INIT_STATES = 50  # every LIBERO task ships 50 initial states


def add_scene_arguments(
    parser: argparse.ArgumentParser, default_states: str, states_help: str, heldout_help: str
) -> None:
    """Add --suites, --tasks, --init-states and --allow-heldout-suite to ``parser``."""
    parser.add_argument("--suites", nargs="+", default=list(ALLOWED_SUITES), help="LIBERO suites (default: all 4)")
    parser.add_argument("--tasks", nargs="+", default=None, help="task indices (e.g. 0 3 5-7) per suite; default all")
    parser.add_argument("--init-states", nargs="+", default=[default_states], help=states_help)
    parser.add_argument("--allow-heldout-suite", action="store_true", help=heldout_help)


def check_size(size: Sequence[int]) -> tuple[int, int]:
    """Validate ``--size H W``; returns (H, W)."""
    height, width = size
    if not (16 <= height <= 1024 and 16 <= width <= 1024):
        raise R2CError(f"--size {height} {width} is out of range; use 16..1024 pixels per side.")
    return height, width


def new_output_dir(path: Path) -> Path:
    """The absolute ``--out`` folder, refused when it already exists (the tools never overwrite)."""
    out = path.expanduser().absolute()
    if out.exists():
        raise R2CError(f"output folder {out} already exists; choose a new --out or remove it first.")
    return out


def plan_from_args(args: argparse.Namespace, count: int) -> list[EpisodePlan]:
    """Validate the scene flags added by :func:`add_scene_arguments` and plan ``count`` distinct scenes."""
    for suite in args.suites:
        check_suite(suite, args.allow_heldout_suite)
    if len(set(args.suites)) != len(args.suites):
        raise R2CError("each suite may be given only once in --suites.")
    tasks = None if args.tasks is None else parse_index_list(args.tasks, "task index")
    states = parse_index_list(args.init_states, "initial state")
    if max(states) >= NUM_INIT_STATES:
        raise R2CError(
            f"initial state {max(states)} is out of range; LIBERO tasks have initial states 0..{NUM_INIT_STATES - 1}."
        )
    counts = {suite: num_tasks(suite, args.allow_heldout_suite) for suite in args.suites}
    return plan_episodes(args.suites, tasks, states, count, args.seed, counts)


@dataclass(frozen=True)
class EpisodePlan:
    """One episode to record: the LIBERO task, its initial state and the seed of the arm path."""

    suite: str
    task_index: int
    init_state: int
    motion_seed: int


def parse_index_list(tokens: Sequence[str], what: str) -> list[int]:
    """Parse ``["0", "3-5"]`` into ``[0, 3, 4, 5]`` (inclusive ranges, order kept, duplicates dropped)."""
    out: list[int] = []
    for token in tokens:
        try:
            if "-" in token.strip("-") and not token.startswith("-"):
                lo, hi = (int(part) for part in token.split("-", 1))
                values = list(range(lo, hi + 1)) if lo <= hi else []
            else:
                values = [int(token)]
        except ValueError:
            raise R2CError(f"{what} '{token}' is not an integer or a range like 0-9.") from None
        if not values or min(values) < 0:
            raise R2CError(f"{what} '{token}' must be non-negative and a range must not be empty.")
        out += [v for v in values if v not in out]
    return out


def _motion_seed(seed: int, suite: str, task: int, state: int) -> int:
    """Seed of one episode's path, independent of which other episodes are recorded."""
    suite_code = int.from_bytes(suite.encode(), "little") % (2**31)
    return int(np.random.SeedSequence([seed, suite_code, task, state]).generate_state(1)[0])


def plan_episodes(
    suites: Sequence[str],
    tasks: Sequence[int] | None,
    init_states: Sequence[int],
    episodes: int,
    seed: int,
    task_counts: dict[str, int],
) -> list[EpisodePlan]:
    """Choose ``episodes`` distinct (suite, task, initial state) triples, alternating suites, seeded.

    Within each suite the (task, state) pairs are shuffled with ``seed``; suites then take turns, so a small
    recording still spans every suite given. The plan is sorted by suite and task so one simulator serves each task.
    """
    rng = np.random.default_rng(seed)
    pools: list[list[tuple[str, int, int]]] = []
    for suite in suites:
        chosen = list(range(task_counts[suite])) if tasks is None else list(tasks)
        bad = [t for t in chosen if t >= task_counts[suite]]
        if bad:
            raise R2CError(
                f"task index {bad[0]} is out of range for {suite}, which has tasks 0..{task_counts[suite] - 1}."
            )
        pool = [(suite, t, s) for t in chosen for s in init_states]
        pools.append([pool[i] for i in rng.permutation(len(pool))])
    available = sum(len(p) for p in pools)
    if episodes > available:
        raise R2CError(
            f"--episodes {episodes} asks for more episodes than the {available} distinct "
            "(suite, task, initial state) choices given."
        )
    picked: list[tuple[str, int, int]] = []
    turn = 0
    while len(picked) < episodes:
        pool = pools[turn % len(pools)]
        if pool:
            picked.append(pool.pop(0))
        turn += 1
    order = {s: i for i, s in enumerate(suites)}
    picked.sort(key=lambda x: (order[x[0]], x[1], x[2]))
    return [EpisodePlan(s, t, st, _motion_seed(seed, s, t, st)) for s, t, st in picked]
