"""Success statistics of evaluation episodes: the Wilson score interval and the per task x mode summary."""

from __future__ import annotations

from collections.abc import Iterable
import math

Z_95 = 1.959963984540054  # standard normal quantile at 0.975


def wilson_interval(successes: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (95% by default)."""
    if n < 1 or not 0 <= successes <= n:
        raise ValueError(f"Wilson interval needs n >= 1 and 0 <= successes <= n, got {successes}/{n}")
    p = successes / n
    denom = 1 + z * z / n
    center = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    # The ends at 0/n and n/n are exactly 0 and 1 (the formula gives them up to rounding).
    low = 0.0 if successes == 0 else max(0.0, center - half)
    high = 1.0 if successes == n else min(1.0, center + half)
    return low, high


def summarize(records: Iterable[dict], tasks: Iterable[str], modes: Iterable[str],
              max_reward: int) -> list[dict]:
    """Per task x mode (in the given order): n, successes, rate, Wilson low / high, and partial progress:
    reached[r] = episodes whose highest reward was at least r (the env's ladder, r = 1..max_reward: gym-aloha's
    1..4; Meta-World's success is its only rung)."""
    records = list(records)
    out = []
    for task in tasks:
        for mode in modes:
            group = [r for r in records if r["task"] == task and r["mode"] == mode]
            if not group:
                continue
            n, k = len(group), sum(bool(r["success"]) for r in group)
            low, high = wilson_interval(k, n)
            reached = {str(r): sum(int(e["max_reward"]) >= r for e in group) for r in range(1, max_reward + 1)}
            out.append({"task": task, "mode": mode, "n": n, "successes": k, "rate": k / n,
                        "wilson_low": low, "wilson_high": high, "reached": reached})
    return out


def summarize_groups(records: Iterable[dict], modes: Iterable[str], group_of) -> list[dict]:
    """Per difficulty group x mode (groups in first-seen task order): the episodes of its tasks pooled, with
    n, successes, rate, Wilson low / high and the tasks it holds."""
    records = list(records)
    groups: dict[str, list[str]] = {}
    for r in records:
        tasks = groups.setdefault(group_of(r["task"]), [])
        if r["task"] not in tasks:
            tasks.append(r["task"])
    out = []
    for group, tasks in groups.items():
        for mode in modes:
            pool = [r for r in records if r["task"] in tasks and r["mode"] == mode]
            if not pool:
                continue
            n, k = len(pool), sum(bool(r["success"]) for r in pool)
            low, high = wilson_interval(k, n)
            out.append({"group": group, "mode": mode, "tasks": tasks, "n": n, "successes": k, "rate": k / n,
                        "wilson_low": low, "wilson_high": high})
    return out
