"""Statistics of closed-loop success: Wilson intervals of a rate and exact McNemar tests of paired episodes."""

from __future__ import annotations

import math
from collections.abc import Sequence


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score 95 % interval of a success rate (0, 1 for n = 0)."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def mcnemar_exact(a: Sequence[bool], b: Sequence[bool]) -> dict[str, float | int]:
    """Exact two-sided McNemar test of two methods run on the same episodes (``a[i]``, ``b[i]`` successes).

    Returns ``{"a_only": n10, "b_only": n01, "p": p}``: the discordant pairs and the two-sided binomial p-value
    of ``min(n10, n01)`` under p = 1/2 (1.0 when no pair is discordant).
    """
    if len(a) != len(b):
        raise ValueError(f"paired successes need the same episodes, got {len(a)} and {len(b)}.")
    a_only = sum(1 for x, y in zip(a, b, strict=True) if x and not y)
    b_only = sum(1 for x, y in zip(a, b, strict=True) if y and not x)
    n = a_only + b_only
    if n == 0:
        return {"a_only": 0, "b_only": 0, "p": 1.0}
    k = min(a_only, b_only)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2**n
    return {"a_only": a_only, "b_only": b_only, "p": min(1.0, 2.0 * tail)}
