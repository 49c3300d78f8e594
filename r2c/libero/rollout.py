"""`r2c libero rollout`: closed-loop success of a nominal-camera policy under camera shifts, with and without CoRe.

For every displacement and episode index the scene (initial state, object placement) and the moved camera
(a seeded position ``d`` metres from the nominal one, aimed at the table centre as in `r2c libero shifts`) are
fixed; every condition then runs the same episode from the same simulator state, so conditions are compared
on identical episodes. Each finished episode is appended to ``episodes.jsonl`` at once: an interrupted run
resumes where it stopped. The summary (success rate and Wilson 95 % interval per condition and displacement)
goes to ``rollout.json`` (`--json`), ``table.md`` and ``success.png``; a few episodes are saved as videos of
what the policy saw under each condition. See docs/policy.md.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
from collections.abc import Iterator, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from r2c.atomic import atomic_write_json, atomic_write_text
from r2c.libero import rollout_episodes
from r2c.libero.rollout_config import (
    CAMERA_TRIES,
    DEFAULT_CONDITIONS,
    DEFAULT_DISPLACEMENTS,
    DEFAULT_MODELS,
    DEFAULT_POLICY,
    EPISODES_FILE,
    EpisodeSpec,
    RolloutConfig,
    _seed,
    _validate,
    build_parser,
    load_references,
)
from r2c.libero.rollout_episodes import _init_worker, _run_spec, _Worker
from r2c.libero.rollout_report import _plot, _write_video, displacement_key, markdown_table, summarise
from r2c.libero.statistics import wilson_interval

__all__ = [
    "CAMERA_TRIES",
    "DEFAULT_CONDITIONS",
    "DEFAULT_DISPLACEMENTS",
    "DEFAULT_MODELS",
    "DEFAULT_POLICY",
    "EPISODES_FILE",
    "EpisodeSpec",
    "RolloutConfig",
    "_Worker",
    "_done",
    "_init_worker",
    "_plot",
    "_run_spec",
    "_seed",
    "_validate",
    "_write_video",
    "build_parser",
    "load_references",
    "main",
    "markdown_table",
    "run",
    "summarise",
    "wilson_interval",
]


def _done(path: Path, key: str) -> list[dict[str, Any]]:
    """Records of an earlier run of the same configuration (a torn last line is dropped)."""
    if not path.is_file():
        return []
    out = []
    for line in path.read_text().splitlines():
        with contextlib.suppress(ValueError):
            row = json.loads(line)
            if row.get("config") == key:
                out.append(row)
    return out


def run(config: RolloutConfig, out: Path, workers: int = 1, videos: int = 2, quiet: bool = False) -> dict[str, Any]:
    """Run (or finish) the rollout into ``out``; returns the summary."""
    from tqdm import tqdm

    out.mkdir(parents=True, exist_ok=True)
    key = config.key()
    atomic_write_json(out / "config.json", {"key": key, **asdict(config)})
    log = out / EPISODES_FILE
    records = _done(log, key)
    have = {(r["displacement"], r["episode"]) for r in records}
    per_spec = len(config.conditions) * len(config.modes())
    have = {k for k in have if sum((r["displacement"], r["episode"]) == k for r in records) >= per_spec}
    records = [r for r in records if (r["displacement"], r["episode"]) in have]
    specs = [EpisodeSpec(d, k) for d in config.displacements for k in range(config.episodes) if (d, k) not in have]
    jobs = [(s, config.conditions if s.index < videos else ()) for s in specs]
    (out / "videos").mkdir(exist_ok=True)
    bar = tqdm(total=len(specs), unit="episode", disable=quiet, desc="rollout")

    def results() -> Iterator[list[dict[str, Any]]]:
        if workers == 1:
            _init_worker(config)
            try:
                for job in jobs:
                    yield _run_spec(job)
            finally:
                worker = rollout_episodes._WORKER  # set by _init_worker, read after it ran
                if worker is not None:
                    worker.scene.close()
        else:
            import multiprocessing as mp

            with mp.get_context("spawn").Pool(workers, _init_worker, (config,)) as pool:
                yield from pool.imap_unordered(_run_spec, jobs)

    with log.open("a") as handle:
        for rows in results():
            for row in rows:
                frames = row.pop("_video")
                if frames:
                    how = "" if row["mode"] == "direct" else f"_{row['mode']}{row['latency_ms']:g}ms"
                    name = f"{row['condition']}_{displacement_key(row['displacement'])}m{how}_ep{row['episode']}.mp4"
                    _write_video(frames, out / "videos" / name, config.fps)
                row["config"] = key
                handle.write(json.dumps(row) + "\n")
            handle.flush()
            os.fsync(handle.fileno())
            records += rows
            bar.update(1)
    bar.close()
    summary = summarise(records, config)
    atomic_write_json(out / "rollout.json", summary)
    atomic_write_text(out / "table.md", markdown_table(summary, config))
    if summary["success"]:
        _plot(summary, config, out / "success.png")
    return summary


def main(argv: Sequence[str]) -> int:
    args = build_parser().parse_args(list(argv))
    config = _validate(args)
    summary = run(config, args.out, workers=args.workers, videos=args.videos, quiet=args.quiet)
    if args.json is not None:
        atomic_write_json(args.json, summary)
    print(markdown_table(summary, config), end="")
    print(f"results: {args.out}/ (rollout.json, table.md, success.png, videos/)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
