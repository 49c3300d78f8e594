"""Running shard tasks: in-process for one worker, in a forkserver process pool for more, with a progress bar."""

from __future__ import annotations

import multiprocessing as mp
import os
import queue as queue_module
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager
from typing import Any

from r2c.data.lerobot_source import EpisodeReadError
from r2c.data.shard_builder import ShardTask, build_shard, init_worker

# on_done(task, manifest entry or None, EpisodeReadError or None); it may raise to stop the run.
OnDone = Callable[[ShardTask, dict | None, Exception | None], None]


def run_tasks(
    tasks: Sequence[Any], workers: int, progress: bool, on_done: OnDone, builder: Callable[..., dict] = build_shard
) -> tuple[float, float]:
    """Run the shard tasks in-process (one worker) or in a process pool, with a frames/s progress bar.

    ``builder(task, progress=None)`` builds one task (a module-level function, so that it pickles); a task has
    ``shard`` and ``frame_indices``. Returns (seconds to start the workers, seconds of work once they run).
    """
    from tqdm import tqdm

    total = sum(len(t.frame_indices) for t in tasks)
    # Without an explicit ``disable`` tqdm honours TQDM_DISABLE=1 from the environment.
    quiet = {} if progress else {"disable": True}
    bar = tqdm(total=total, unit=" frames", desc="build-pairs", dynamic_ncols=True, **quiet)
    try:
        if workers == 1 or len(tasks) <= 1:
            started = time.perf_counter()
            _run_inline(tasks, bar, on_done, builder)
            return 0.0, time.perf_counter() - started
        return _run_pool(tasks, workers, bar, on_done, builder)
    finally:
        bar.close()


def _run_inline(tasks: Sequence[Any], bar: Any, on_done: Callable, builder: Callable[..., dict]) -> None:
    with single_threaded():
        for task in tasks:
            try:
                entry = builder(task, progress=bar.update)
            except EpisodeReadError as err:
                on_done(task, None, err)
                continue
            on_done(task, entry, None)


@contextmanager
def single_threaded() -> Iterator[None]:
    """One thread for OpenCV and torch (LeRobot's decoder returns torch tensors) while building in-process, as
    in a pool worker: on a shared machine their thread pools only contend. Restores the settings after."""
    import cv2
    import torch

    cv_threads, torch_threads = cv2.getNumThreads(), torch.get_num_threads()
    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    try:
        yield
    finally:
        cv2.setNumThreads(cv_threads)
        torch.set_num_threads(torch_threads)


_PRELOAD = ["r2c.data.shard_builder", "lerobot.datasets.video_utils"]


def pool_context(start: bool = False) -> mp.context.BaseContext:
    """forkserver where the platform has it (workers fork from a clean server that imported the heavy modules
    once), else spawn; never plain fork from a process that may hold threads. ``start`` launches the fork
    server now, so its imports overlap with the main process opening the dataset."""
    if "forkserver" in mp.get_all_start_methods():
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(_PRELOAD)
        if start:
            from multiprocessing import forkserver

            forkserver.ensure_running()
        return ctx
    return mp.get_context("spawn")


def _warm_up(seconds: float) -> int:
    """A trivial task that keeps its worker busy briefly, so each warm-up task lands on its own process."""
    time.sleep(seconds)
    return os.getpid()


def _run_pool(
    tasks: Sequence[Any], workers: int, bar: Any, on_done: Callable, builder: Callable[..., dict]
) -> tuple[float, float]:
    started = time.perf_counter()
    ctx = pool_context()
    progress = ctx.Queue()
    workers = min(workers, len(tasks))
    # Longest episodes first, so one long episode does not finish alone at the end.
    ordered = sorted(tasks, key=lambda t: -len(t.frame_indices))
    with ProcessPoolExecutor(
        max_workers=workers, mp_context=ctx, initializer=init_worker, initargs=(progress, os.getpid())
    ) as pool:
        # Start every worker before timing the work, so frames/s measures building, not process start-up.
        for future in [pool.submit(_warm_up, 0.05) for _ in range(workers)]:
            future.result()
        ready = time.perf_counter()
        futures: dict[Future, Any] = {pool.submit(builder, t): t for t in ordered}
        pending = set(futures)
        try:
            while pending:
                done, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
                _drain(progress, bar)
                for future in sorted(done, key=lambda f: futures[f].shard):
                    err = future.exception()
                    if err is not None and not isinstance(err, EpisodeReadError):
                        raise err
                    on_done(futures[future], future.result() if err is None else None, err)
        except BaseException:
            for future in pending:
                future.cancel()
            raise
        finally:
            _drain(progress, bar)
    return ready - started, time.perf_counter() - ready


def _drain(progress: Any, bar: Any) -> None:
    while True:
        try:
            bar.update(progress.get_nowait())
        except queue_module.Empty:
            return
