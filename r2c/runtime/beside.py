"""One shared worker thread that runs a step's independent stages beside the calling thread.

A robot step at 224x224 has two pairs of stages that read the same inputs and do not depend on each other: the
visibility check and the sub-pixel colour of the re-render, and the reference's agreement gate and its shading
correction. Both are numpy and OpenCV work that releases the GIL, so on a second core they overlap (measured on
the 2-core development VM: 4.3 -> 2.9 ms and 3.2 -> 2.6 ms), while ONNX Runtime's workers, which the network
needs, sleep. Results are those of running them one after the other: each stage is a pure function of its
inputs.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

_POOL: ThreadPoolExecutor | None = None
_LOCK = threading.Lock()


def run_beside[T](fn: Callable[..., T], /, *args: Any, **kwargs: Any) -> Future[T]:
    """Start ``fn(*args, **kwargs)`` on the shared worker thread; ``.result()`` returns its value or raises its
    exception. One worker for every pipeline of the process: a second stage waits for the first."""
    global _POOL
    with _LOCK:
        if _POOL is None:
            _POOL = ThreadPoolExecutor(max_workers=1, thread_name_prefix="r2c-beside")
        pool = _POOL
    return pool.submit(fn, *args, **kwargs)


def _forget_pool_after_fork() -> None:
    # A forked child (multiprocessing workers, a DataLoader) inherits the pool object but not its thread, so work
    # handed to it would wait forever: the child starts its own pool on first use.
    global _POOL, _LOCK
    _POOL, _LOCK = None, threading.Lock()


os.register_at_fork(after_in_child=_forget_pool_after_fork)
