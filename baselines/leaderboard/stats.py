"""Oracle-normalised scores and their aggregate statistics with stratified bootstrap intervals.

Per task, s = (J̄_greedy − J) / (J̄_greedy − J̄_oracle) with the references' means over the task's test
seeds: greedy 0, oracle 1, above 1 allowed. Scores of a method are a list of per-task arrays of units:
training runs (each run's mean score on the task) for learned methods, episodes for one-run policies
(heuristics, planners); every interval says which unit it resamples.

The aggregates (IQM, mean, optimality gap; Agarwal et al., 2021) are defined once, on per-task arrays.
Rectangular data (the same number of units on every task: runs × tasks) goes through rliable's
stratified bootstrap, which draws from numpy's global generator: it is seeded with ``seed`` right
before, and the seed is recorded. Ragged data (episodes, whose count differs between tasks) is
resampled the same way, each task independently, with a ``numpy.random.Generator(seed)``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

__all__ = ["AGGREGATES", "aggregates", "interval_estimates", "normalised", "performance_profile", "poi_interval",
           "probability_of_improvement"]

Scores = Sequence[np.ndarray]  # one 1-D array of units per task


def normalised(j: np.ndarray, j_greedy: float, j_oracle: float) -> np.ndarray:
    """Oracle-normalised score (J̄_greedy − J) / (J̄_greedy − J̄_oracle) of hard J values ``j``."""
    return (j_greedy - np.asarray(j, dtype=float)) / (j_greedy - j_oracle)


# Units lie on the last axis of each task's array, so one definition serves a point estimate ((n,) per
# task) and a whole bootstrap ((reps, n) per task).
def _iqm(tasks: Scores) -> np.ndarray:
    # scipy.stats.trim_mean(x, 0.25) (rliable's aggregate_iqm): drop int(n/4) units at each end, average the rest;
    # written out because scipy's per-call overhead dominates 50 000 bootstrap calls.
    pooled = np.sort(np.concatenate(tasks, axis=-1), axis=-1)
    cut = int(0.25 * pooled.shape[-1])
    return pooled[..., cut:pooled.shape[-1] - cut].mean(axis=-1)


def _mean(tasks: Scores) -> np.ndarray:
    return np.mean([t.mean(axis=-1) for t in tasks], axis=0)


def _gap(tasks: Scores, gamma: float = 1.0) -> np.ndarray:
    return gamma - np.minimum(np.concatenate(tasks, axis=-1), gamma).mean(axis=-1)


# name -> statistic of per-task unit arrays: IQM pools every unit of every task (25 % trimmed mean); the
# mean weighs tasks equally; the optimality gap is γ − mean(min(s, γ)) with γ = 1 (the oracle).
AGGREGATES: dict[str, Callable[[Scores], np.ndarray]] = {"IQM": _iqm, "mean": _mean, "optimality_gap": _gap}


def aggregates(tasks: Scores) -> np.ndarray:
    """IQM, mean and optimality gap of per-task unit arrays: (3,) for (n_t,) arrays, (3, R) for (R, n_t)."""
    return np.array([f(tasks) for f in AGGREGATES.values()])


def _columns(m: np.ndarray) -> list[np.ndarray]:
    return [m[:, j] for j in range(m.shape[1])]


def interval_estimates(tasks: Scores, reps: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Point estimates and 95 % stratified percentile bootstrap intervals of ``aggregates``.

    Args:
        tasks: one array of units per task.
        reps: bootstrap replicates.
        seed: the bootstrap's seed (global numpy seed for rliable's rectangular path).

    Returns:
        ((3,) point estimates, (2, 3) lower and upper bounds).
    """
    tasks = [np.asarray(t, dtype=float) for t in tasks]
    point = aggregates(tasks)
    if len({t.size for t in tasks}) == 1:
        from rliable import library as rly

        # rliable's StratifiedBootstrap ignores random_state and draws from numpy's global RNG: seed it for
        # the call only, and give the caller's global state back.
        state = np.random.get_state()  # noqa: NPY002
        np.random.seed(seed)  # noqa: NPY002
        try:
            _, cis = rly.get_interval_estimates({"x": np.stack(tasks, axis=1)},
                                                lambda m: aggregates(_columns(m)), reps=reps)
        finally:
            np.random.set_state(state)  # noqa: NPY002
        return point, cis["x"]
    rng = np.random.default_rng(seed)
    boots = [t[rng.integers(0, t.size, size=(reps, t.size))] for t in tasks]
    return point, np.percentile(aggregates(boots), [2.5, 97.5], axis=1)


def probability_of_improvement(x: Scores, y: Scores) -> float:
    """P(X > Y): per task the Mann–Whitney U statistic over n_x n_y pairs (ties count ½), averaged over tasks.

    The pair count is the U statistic's definition (``scipy.stats.mannwhitneyu(x, y).statistic / (n_x n_y)``,
    rliable's ``probability_of_improvement``), written out to be cheap inside a bootstrap.
    """
    probs = []
    for tx, ty in zip(x, y):
        dx, dy = np.asarray(tx, dtype=float)[:, None], np.asarray(ty, dtype=float)[None, :]
        probs.append(((dx > dy) + 0.5 * (dx == dy)).mean())
    return float(np.mean(probs))


def poi_interval(x: Scores, y: Scores, reps: int, seed: int) -> tuple[float, np.ndarray]:
    """P(X > Y) and its 95 % interval, X and Y resampled independently within each task."""
    rng = np.random.default_rng(seed)
    point = probability_of_improvement(x, y)
    x, y = [np.asarray(t, dtype=float) for t in x], [np.asarray(t, dtype=float) for t in y]
    draws = [probability_of_improvement([t[rng.integers(0, t.size, t.size)] for t in x],
                                        [t[rng.integers(0, t.size, t.size)] for t in y]) for _ in range(reps)]
    return point, np.percentile(draws, [2.5, 97.5])


def performance_profile(tasks: Scores, taus: np.ndarray) -> np.ndarray:
    """(len(taus),) fraction of units with score > τ, averaged over tasks (rliable's score distribution)."""
    return np.mean([(np.asarray(t)[:, None] > taus[None, :]).mean(axis=0) for t in tasks], axis=0)
