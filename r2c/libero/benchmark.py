"""`r2c libero benchmark`: closed-loop success of a LeRobot LIBERO policy under camera shifts, view by view.

Each cell of the grid (view, pose source, shift) is one ``lerobot-eval --env.type=r2c_libero`` run: LeRobot's
own evaluation loop, LIBERO's task predicates, the same episodes (task, initial state, camera placement) in
every cell. A cell is written to ``OUT/cells/<cell>/`` only when its run finished (it runs in a temporary folder
that is renamed), so an interrupted benchmark resumes with the cells it lacks. The summary pairs the episodes of
two views at the same shift: success per view and shift (overall and per task, Wilson 95 % intervals) and exact
McNemar tests of the paper's comparisons (reference-guided R2C against Telea and against the bare re-render,
image-only R2C against Telea). See docs/policy.md.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import MISSING, asdict, dataclass, fields
from pathlib import Path
from typing import Any

from r2c.atomic import atomic_write_json, atomic_write_text
from r2c.errors import R2CError
from r2c.libero.statistics import mcnemar_exact, wilson_interval

VIEWS = ("nominal", "raw", "rerender", "telea", "r2c", "r2c-ref")
DEFAULT_SHIFTS = (0.0, 0.1, 0.3, 0.5, 0.7, 0.9)
# (a, b): is view a better than view b on the same episodes?
COMPARISONS = (("r2c-ref", "telea"), ("r2c-ref", "rerender"), ("r2c", "telea"), ("r2c-ref", "r2c"),
               ("telea", "raw"), ("r2c-ref", "raw"))  # fmt: skip
CELLS_DIR = "cells"
EPISODES_FILE = "episodes.jsonl"  # the env's account of every episode (objects lifted, placed; failure type)
FAILURES = ("manipulation", "inconsistent", "no-attempt")


@dataclass(frozen=True)
class Cell:
    """One lerobot-eval run: the policy sees ``view`` of a camera moved ``shift`` m, with the true or estimated pose."""

    view: str
    shift: float
    pose: str = "true"
    camera_family: str = "shift"

    @property
    def camera(self) -> str:
        """The column of the tables: the shift in metres ("0.5"), or a LIBERO-Plus family's name ("orbit")."""
        return f"{self.shift:.1f}" if self.camera_family == "shift" else self.camera_family

    @property
    def name(self) -> str:
        suffix = "-est" if self.pose == "estimated" else ""
        return f"{self.view}{suffix}@{self.camera}"


@dataclass(frozen=True)
class BenchmarkConfig:
    """Everything that fixes the benchmark's episodes (a resumed run must match it)."""

    policy: str
    suite: str
    task_ids: tuple[int, ...]
    episodes: int
    shifts: tuple[float, ...]
    views: tuple[str, ...]
    poses: tuple[str, ...]
    size: int
    camera_seed: int
    seed: int
    episode_length: int | None = None
    families: tuple[str, ...] = ()
    first_state: int = 0
    camera_size: int | None = None  # the agentview camera's pixels for the re-render views (None: ``size``)

    @property
    def cameras(self) -> list[str]:
        """The tables' columns: 0.0 (the nominal camera, when it runs), every shift, then every LIBERO-Plus family."""
        shifts = [f"{s:.1f}" for s in self.shifts]
        if "nominal" in self.views and "0.0" not in shifts:
            shifts.insert(0, "0.0")
        return shifts + list(self.families)

    def cells(self) -> list[Cell]:
        """The grid: ``nominal`` once (no move), every other view at every shift (and LIBERO-Plus camera family)
        and pose source."""
        cells = [Cell("nominal", 0.0)] if "nominal" in self.views else []
        for shift in self.shifts:
            for view in self.views:
                if view == "nominal":
                    continue
                for pose in self.poses:
                    if pose == "estimated" and (view == "raw" or shift == 0.0):
                        continue
                    cells.append(Cell(view, shift, pose))
        for family in self.families:
            for view in self.views:
                if view == "nominal":
                    continue
                for pose in self.poses:
                    if pose == "estimated" and view == "raw":
                        continue
                    cells.append(Cell(view, 0.0, pose, family))
        return cells


def eval_command(config: BenchmarkConfig, cell: Cell, output_dir: Path, episode_log: Path | None = None) -> list[str]:
    """The ``lerobot-eval`` command line of one cell (``episode_log``: the env's per-episode JSONL)."""
    exe = Path(sys.executable).with_name("lerobot-eval")
    cmd = [
        str(exe) if exe.exists() else "lerobot-eval", f"--policy.path={config.policy}", "--policy.device=cpu",
        "--env.type=r2c_libero", f"--env.task={config.suite}",
        f"--env.task_ids=[{','.join(str(t) for t in config.task_ids)}]", f"--env.shift={cell.shift}",
        f"--env.view={cell.view}", f"--env.pose={cell.pose}", f"--env.camera_seed={config.camera_seed}",
        f"--env.observation_height={config.size}", f"--env.observation_width={config.size}",
        f"--eval.n_episodes={config.episodes}", "--eval.batch_size=1", f"--seed={config.seed}",
        f"--output_dir={output_dir}",
    ]  # fmt: skip
    if cell.camera_family != "shift":
        cmd.append(f"--env.camera_family={cell.camera_family}")
    if config.episode_length is not None:
        cmd.append(f"--env.episode_length={config.episode_length}")
    if config.first_state:
        cmd.append(f"--env.first_state={config.first_state}")
    if config.camera_size is not None:
        cmd += [f"--env.camera_height={config.camera_size}", f"--env.camera_width={config.camera_size}"]
    if episode_log is not None:
        cmd.append(f"--env.episode_log={episode_log}")
    return cmd


def run_cell(config: BenchmarkConfig, cell: Cell, out: Path, quiet: bool = False) -> dict[str, Any]:
    """Run one cell unless it is already done; returns its ``eval_info.json``."""
    final = out / CELLS_DIR / cell.name
    info_path = final / "eval_info.json"
    if info_path.is_file():
        return json.loads(info_path.read_text())
    partial = out / CELLS_DIR / f".{cell.name}.partial"
    shutil.rmtree(partial, ignore_errors=True)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1",
           "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}  # fmt: skip
    started = time.perf_counter()
    log = out / CELLS_DIR / f".{cell.name}.log"
    episodes = out / CELLS_DIR / f".{cell.name}.episodes.jsonl"
    log.parent.mkdir(parents=True, exist_ok=True)
    episodes.unlink(missing_ok=True)
    with open(log, "w") as handle:
        command = eval_command(config, cell, partial, episodes)
        code = subprocess.call(command, stdout=handle, stderr=subprocess.STDOUT, env=env)
    if code != 0 or not (partial / "eval_info.json").is_file():
        tail = log.read_text(errors="replace")[-1500:]
        raise R2CError(f"lerobot-eval failed for cell {cell.name} (exit {code}); its log ends:\n{tail}")
    if episodes.is_file():
        os.replace(episodes, partial / EPISODES_FILE)
    shutil.rmtree(final, ignore_errors=True)
    os.replace(partial, final)
    log.unlink(missing_ok=True)
    if not quiet:
        print(f"cell {cell.name}: done in {time.perf_counter() - started:.0f} s", flush=True)
    return json.loads(info_path.read_text())


def episode_successes(info: dict[str, Any]) -> dict[tuple[int, int], bool]:
    """``{(task_id, episode index): success}`` from a lerobot-eval ``eval_info.json``."""
    out: dict[tuple[int, int], bool] = {}
    for task in info.get("per_task", []):
        for i, success in enumerate(task["metrics"]["successes"]):
            out[(int(task["task_id"]), i)] = bool(success)
    return out


def read_failures(path: Path) -> dict[str, int]:
    """Failure types counted over a cell's ``episodes.jsonl`` (torn last lines skipped)."""
    counts = dict.fromkeys(FAILURES, 0)
    if not path.is_file():
        return counts
    for line in path.read_text().splitlines():
        try:
            kind = json.loads(line).get("failure")
        except json.JSONDecodeError:
            continue
        if kind in counts:
            counts[kind] += 1
    return counts


def summarise(
    infos: dict[str, dict[str, Any]], config: BenchmarkConfig, failures: dict[str, dict[str, int]] | None = None
) -> dict[str, Any]:
    """The benchmark JSON from the finished cells' eval infos (keyed by cell name) and their failure counts."""
    episodes = {name: episode_successes(info) for name, info in infos.items()}
    success: dict[str, dict[str, float]] = {}
    interval: dict[str, dict[str, list[float]]] = {}
    per_task: dict[str, dict[str, dict[str, float]]] = {}
    for cell in config.cells():
        runs = episodes.get(cell.name)
        if not runs:
            continue
        row = cell.name.split("@")[0]
        key = cell.camera
        hits, n = sum(runs.values()), len(runs)
        success.setdefault(row, {})[key] = round(hits / n, 4)
        interval.setdefault(row, {})[key] = [round(x, 4) for x in wilson_interval(hits, n)]
        for task in sorted({t for t, _ in runs}):
            values = [s for (t, _), s in runs.items() if t == task]
            per_task.setdefault(row, {}).setdefault(key, {})[str(task)] = round(sum(values) / len(values), 4)
    tests: dict[str, dict[str, dict[str, float | int]]] = {}
    for camera in config.cameras:
        for pose in config.poses:
            suffix = "-est" if pose == "estimated" else ""
            for a, b in COMPARISONS:
                name_a = f"{a}{suffix if a != 'raw' else ''}@{camera}"
                name_b = f"{b}{suffix if b != 'raw' else ''}@{camera}"
                if name_a not in episodes or name_b not in episodes:
                    continue
                common = sorted(set(episodes[name_a]) & set(episodes[name_b]))
                result = mcnemar_exact([episodes[name_a][k] for k in common], [episodes[name_b][k] for k in common])
                tests.setdefault(f"{a}{suffix} vs {b}{suffix if b != 'raw' else ''}", {})[camera] = {
                    **result, "n": len(common),
                }
    failure_table: dict[str, dict[str, dict[str, int]]] = {}
    for name, counts in (failures or {}).items():
        row, shift = name.split("@")
        failure_table.setdefault(row, {})[shift] = counts
    return {"success": success, "interval95": interval, "per_task": per_task, "mcnemar": tests,
            "failures": failure_table, "cells": sorted(infos), "config": asdict(config)}  # fmt: skip


def markdown_table(summary: dict[str, Any], config: BenchmarkConfig) -> str:
    """Success per view (rows) and shift (columns) as a Markdown table, with the McNemar p-values below."""
    keys = config.cameras
    heads = [f"{k} m" if k[0].isdigit() else k for k in keys]
    lines = ["| view | " + " | ".join(heads) + " |", "|---" * (len(keys) + 1) + "|"]
    for row, values in summary["success"].items():
        cells = []
        for k in keys:
            if k in values:
                lo, hi = summary["interval95"][row][k]
                cells.append(f"{100 * values[k]:.0f} % [{100 * lo:.0f}-{100 * hi:.0f}]")
            else:
                cells.append("")
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    if summary["mcnemar"]:
        lines += ["", "| paired test (exact McNemar p; a-only / b-only episodes) | "
                  + " | ".join(heads) + " |", "|---" * (len(keys) + 1) + "|"]  # fmt: skip
        for name, values in summary["mcnemar"].items():
            cells = [f"{values[k]['p']:.3g} ({values[k]['a_only']}/{values[k]['b_only']})" if k in values else ""
                     for k in keys]  # fmt: skip
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    if any(sum(c.values()) for row in summary.get("failures", {}).values() for c in row.values()):
        lines += ["", "| failures (manipulation / inconsistent / no attempt) | "
                  + " | ".join(heads) + " |", "|---" * (len(keys) + 1) + "|"]  # fmt: skip
        for row, values in summary["failures"].items():
            cells = ["/".join(str(values[k][f]) for f in FAILURES) if k in values else "" for k in keys]
            lines.append(f"| {row} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


# Settings that only choose which cells run; a results folder can be extended along them.
GRID_FIELDS = frozenset({"views", "shifts", "poses", "families"})


def run(config: BenchmarkConfig, out: Path, workers: int = 2, quiet: bool = False) -> dict[str, Any]:
    """Run every missing cell (``workers`` at a time), then write ``benchmark.json`` and ``table.md``."""
    out.mkdir(parents=True, exist_ok=True)
    stamp = out / "config.json"
    if stamp.is_file():
        # The grid may grow or shrink (views, shifts, pose sources: each cell is its own folder); what every cell's
        # episodes depend on may not change.
        old, new = json.loads(stamp.read_text()), json.loads(json.dumps(asdict(config)))
        # A setting added after a folder was written reads as its default there.
        defaults = {f.name: f.default for f in fields(BenchmarkConfig) if f.default is not MISSING}
        differ = sorted(
            k for k in old.keys() | new.keys()
            if k not in GRID_FIELDS and old.get(k, defaults.get(k)) != new.get(k, defaults.get(k))
        )  # fmt: skip
        if differ:
            raise R2CError(
                f"{out} holds a benchmark with other settings ({', '.join(differ)}); choose a new --out or remove it."
            )
    atomic_write_json(stamp, asdict(config))
    cells = config.cells()
    with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
        infos = dict(zip([c.name for c in cells], pool.map(lambda c: run_cell(config, c, out, quiet), cells),
                         strict=True))  # fmt: skip
    failures = {c.name: read_failures(out / CELLS_DIR / c.name / EPISODES_FILE) for c in cells}
    summary = summarise(infos, config, failures)
    atomic_write_json(out / "benchmark.json", summary)
    atomic_write_text(out / "table.md", markdown_table(summary, config))
    if not quiet:
        print(markdown_table(summary, config))
    return summary


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="r2c libero benchmark",
        description="Closed-loop success of a LeRobot LIBERO policy under camera shifts, for each view "
        "(nominal, raw, re-render, Telea, R2C, reference-guided R2C), through lerobot-eval --env.type=r2c_libero.",
    )
    parser.add_argument("--policy", required=True, help="a LeRobot policy folder or hub id (LIBERO layout)")
    parser.add_argument("--out", type=Path, required=True, help="results folder (an existing one is resumed)")
    parser.add_argument("--suite", default="libero_object")
    parser.add_argument("--task-ids", nargs="+", type=int, default=list(range(10)))
    parser.add_argument("--episodes", type=int, default=20,
                        help="episodes per task and cell (initial states FIRST..FIRST+N-1)")
    parser.add_argument("--first-state", type=int, default=0,
                        help="initial state of each task's first episode (FIRST; new episodes for a finished grid)")
    parser.add_argument("--shifts", nargs="+", type=float, default=list(DEFAULT_SHIFTS))
    parser.add_argument("--families", nargs="+", default=[], choices=("orbit", "distance", "yawpitch"),
                        help="LIBERO-Plus camera perturbations to add beside the shifts (drawn from its ranges)")
    parser.add_argument("--views", nargs="+", default=list(VIEWS), choices=VIEWS)
    parser.add_argument("--poses", nargs="+", default=["true"], choices=["true", "estimated"])
    parser.add_argument("--size", type=int, default=128, help="observation height and width (the policy's)")
    parser.add_argument("--camera-size", type=int, default=None,
                        help="height and width of the moved camera's view for the re-render views: re-rendered, "
                        "restored and its pose estimated at this size, then resized to --size (default: --size)")
    parser.add_argument("--camera-seed", type=int, default=0)
    parser.add_argument("--seed", type=int, default=1000, help="lerobot-eval's --seed")
    parser.add_argument("--episode-length", type=int, default=None, help="control steps (default: LeRobot's)")
    parser.add_argument("--workers", type=int, default=2, help="cells run side by side")
    parser.add_argument("--quiet", action="store_true")
    return parser


def main(argv: Sequence[str]) -> int:
    args = build_parser().parse_args(list(argv))
    if args.episodes < 1 or args.workers < 1:
        raise R2CError("--episodes and --workers must be at least 1.")
    if args.first_state < 0:
        raise R2CError("--first-state must be 0 or more.")
    if any(not 0.0 <= s <= 2.0 for s in args.shifts):
        raise R2CError("every --shifts value must be between 0 and 2 metres.")
    if args.camera_size is not None and args.camera_size < 8:
        raise R2CError(f"--camera-size must be at least 8 pixels, got {args.camera_size}.")
    policy = args.policy
    if Path(policy).exists():
        if not (Path(policy) / "config.json").is_file():
            raise R2CError(f"{policy} is not a saved LeRobot policy (no config.json).")
        policy = str(Path(policy).resolve())
    config = BenchmarkConfig(
        policy, args.suite, tuple(args.task_ids), args.episodes, tuple(args.shifts), tuple(args.views),
        tuple(args.poses), args.size, args.camera_seed, args.seed, args.episode_length, tuple(args.families),
        args.first_state, None if args.camera_size == args.size else args.camera_size,
    )  # fmt: skip
    run(config, args.out, workers=args.workers, quiet=args.quiet)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
