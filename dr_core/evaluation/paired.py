"""The paired difference of two methods of one run (cdl - ddl: what the coverage-aware library
adds), per level, with a bootstrap 95% interval.

Both methods replay the same test episodes at the same seeds, so an episode of one is paired
with the same (task, episode, seed) of the other. The difference of a level is the mean over
its tasks of each task's mean paired difference, the level mean's weighting; the bootstrap
resamples each task's pairs with replacement (stratified by task, so every task keeps its
weight) and takes the 2.5th and 97.5th percentiles.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from dr_core.evaluation.store import EpisodeRow

N_BOOT = 10_000
BOOT_SEED = 0  # the interval of a run is the same on every read of it


@dataclass(frozen=True)
class PairedDifference:
    """``a - b`` in success points (percent) over one group of tasks."""

    mean: float | None
    low: float | None  # bootstrap 2.5th percentile
    high: float | None  # bootstrap 97.5th percentile
    pairs: int  # episodes both methods ran
    tasks: int  # tasks with at least one pair
    differing: int  # pairs whose outcomes differ

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def paired_difference(
    rows: Iterable[EpisodeRow],
    a: str,
    b: str,
    tasks: Sequence[str],
    n_boot: int = N_BOOT,
    seed: int = BOOT_SEED,
) -> PairedDifference:
    """``a - b`` over ``tasks``: the mean of the per-task mean paired differences, and its
    stratified bootstrap 95% interval."""
    wanted = set(tasks)
    outcome: dict[str, dict[tuple[str, int, int], bool]] = {a: {}, b: {}}
    for r in rows:
        if r.method in outcome and r.task in wanted:
            outcome[r.method][(r.task, r.episode, r.seed)] = r.success
    by_task: dict[str, list[float]] = {}
    for key in sorted(outcome[a].keys() & outcome[b].keys()):
        by_task.setdefault(key[0], []).append(float(outcome[a][key]) - float(outcome[b][key]))
    pairs = sum(len(d) for d in by_task.values())
    differing = sum(1 for d in by_task.values() for x in d if x != 0.0)
    if not by_task:
        return PairedDifference(None, None, None, 0, 0, 0)
    rng = np.random.default_rng(seed)
    boot = np.zeros(n_boot)
    for diffs in by_task.values():
        d = np.asarray(diffs)
        boot += d[rng.integers(0, d.size, size=(n_boot, d.size))].mean(axis=1)
    boot *= 100.0 / len(by_task)
    mean = 100.0 * float(np.mean([np.mean(d) for d in by_task.values()]))
    low, high = np.percentile(boot, [2.5, 97.5])
    return PairedDifference(mean, float(low), float(high), pairs, len(by_task), differing)
