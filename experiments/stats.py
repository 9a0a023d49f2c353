"""The reports' statistics: IQM with a bootstrap CI, probability of improvement, the exact Mann-Whitney test, and Holm's
adjustment over each report's family of comparisons.

The intervals are 95% percentile bootstraps over seeds (rliable's definitions, computed with scipy): with 10 seeds a
side they are too narrow (they ignore that the seeds are a small sample), so the exact test stands beside them. An
interval that has shrunk to a point is degenerate (every resample orders the runs alike) and says nothing of
uncertainty.
"""

import functools
import math

import numpy as np

CONFIDENCE = 0.95


def iqm_with_ci(values, resamples: int, seed: int = 0):
    """Interquartile mean and its percentile-bootstrap CI (one task, so the stratified bootstrap resamples its runs)."""
    from scipy import stats

    values = np.asarray(values, float)
    iqm = stats.trim_mean(values, 0.25)
    if len(values) < 2:
        return iqm, (np.nan, np.nan)
    res = stats.bootstrap((values,), lambda x, axis: stats.trim_mean(x, 0.25, axis=axis), n_resamples=resamples,
                          confidence_level=CONFIDENCE, method="percentile", random_state=seed)
    return iqm, (res.confidence_interval.low, res.confidence_interval.high)


def probability_of_improvement(x, y, resamples: int, seed: int = 0):
    """P(X > Y) + P(X = Y) / 2 over runs of X and Y (rliable's definition, via Mann-Whitney U), with a percentile-bootstrap
    CI resampling each method's runs."""
    from scipy import stats

    def poi(a, b, axis=-1):
        a, b = np.expand_dims(a, -1), np.expand_dims(b, -2)
        return ((a > b) + 0.5 * (a == b)).mean(axis=(-1, -2))

    x, y = np.asarray(x, float), np.asarray(y, float)
    point = stats.mannwhitneyu(x, y).statistic / (len(x) * len(y))
    if len(x) < 2 or len(y) < 2:
        return point, (np.nan, np.nan)
    res = stats.bootstrap((x, y), poi, n_resamples=resamples, confidence_level=CONFIDENCE, method="percentile", random_state=seed)
    return point, (res.confidence_interval.low, res.confidence_interval.high)


@functools.lru_cache(maxsize=None)
def _exact_p(x: tuple, y: tuple) -> float:
    from scipy import stats

    if len(x) < 2 or len(y) < 2:  # no test: scipy's permutation method needs two runs a side
        return float("nan")
    if len(set(x + y)) == 1:  # every run alike: nothing to order
        return 1.0
    # The rank sum of x over every split of the pooled runs, counted by dynamic programming over the runs (midranks doubled to
    # integers), not enumerated: 20 runs against 20 are C(40, 20) = 1.4e11 splits. counts[k, s]: the k-run subsets so far
    # whose doubled rank sum is s. The same p as scipy's permutation method over every split (a test holds them equal).
    doubled = np.rint(2 * stats.rankdata(np.concatenate([x, y]))).astype(int)
    n, total = len(x), int(doubled.sum())
    counts = np.zeros((n + 1, total + 1))
    counts[0, 0] = 1.0
    for rank in doubled:
        counts[1:, rank:] += counts[:-1, :total + 1 - rank]  # numpy reads overlapping operands as if copied first
    splits, observed = counts[n], int(doubled[:n].sum())
    # two-sided as scipy's: twice the smaller one-sided p (U and the rank sum of x order the splits alike)
    return float(min(1.0, 2 * min(splits[:observed + 1].sum(), splits[observed:].sum()) / splits.sum()))


def mann_whitney_p(x, y) -> float:
    """Two-sided p of the Mann-Whitney U test, exact: U over every split of the pooled runs (ties counted half), as scipy's
    permutation method with every permutation gives it (its method="exact" is wrong with ties), counted without enumerating."""
    return _exact_p(tuple(sorted(map(float, x))), tuple(sorted(map(float, y))))


def smallest_p(n: int, m: int) -> float:
    """The smallest two-sided exact p that n runs against m can give: both extreme splits of C(n + m, n)."""
    return 2 / math.comb(n + m, n)


def holm(pvalues: list) -> list:
    """Holm's step-down adjustment: the k-th smallest p times (m - k + 1), made monotone, capped at 1."""
    pvalues = [1.0 if not np.isfinite(p) else p for p in pvalues]  # no test counts as no evidence
    order = np.argsort(pvalues, kind="stable")
    adjusted, running = [0.0] * len(pvalues), 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (len(pvalues) - rank) * pvalues[i]))
        adjusted[i] = running
    return adjusted


class Family:
    """The comparisons one report makes, each X against Y on their runs' final returns: P(X > Y) with its CI and the exact
    p, Holm-adjusted over the family once every section has added its own. A section adds a comparison and gets a token
    for its cell; the report fills the tokens in when the family is complete."""

    def __init__(self, resamples: int):
        self.resamples, self.items, self.keys = resamples, [], {}

    def add(self, x, y, what: str) -> str:
        key = (tuple(map(float, x)), tuple(map(float, y)))
        if key not in self.keys:
            poi, ci = probability_of_improvement(x, y, self.resamples)
            self.keys[key] = len(self.items)
            self.items.append(dict(what=what, poi=poi, ci=ci, p=mann_whitney_p(x, y), n=(len(x), len(y))))
        return f"⟦{self.keys[key]}⟧"

    def adjust(self):
        for item, adjusted in zip(self.items, holm([item["p"] for item in self.items])):
            item["p_holm"] = adjusted

    def __len__(self):
        return len(self.items)


def _stratified_resamples(scores_by_task: list, resamples: int, seed: int) -> np.ndarray:
    """(resamples, all runs) of the runs resampled with replacement within each task (rliable's stratified bootstrap)."""
    rng = np.random.default_rng(seed)
    parts = [np.asarray(s, float)[rng.integers(0, len(s), (resamples, len(s)))] for s in scores_by_task]
    return np.concatenate(parts, axis=1)


def aggregate_iqm(scores_by_task: list, resamples: int, seed: int = 0):
    """The interquartile mean of every run's normalised score across the tasks, and its 95% stratified percentile-bootstrap CI
    (rliable's aggregate IQM: the middle half of all runs of all tasks)."""
    from scipy import stats

    pooled = np.concatenate([np.asarray(s, float) for s in scores_by_task])
    samples = stats.trim_mean(_stratified_resamples(scores_by_task, resamples, seed), 0.25, axis=1)
    low, high = np.percentile(samples, [100 * (1 - CONFIDENCE) / 2, 100 * (1 + CONFIDENCE) / 2])
    return float(stats.trim_mean(pooled, 0.25)), (float(low), float(high))


def performance_profile(scores_by_task: list, taus: np.ndarray, resamples: int, seed: int = 0):
    """rliable's performance profile: the share of runs (all tasks pooled) whose normalised score exceeds each tau, with its
    95% stratified percentile-bootstrap band; (profile, low, high)."""
    pooled = np.concatenate([np.asarray(s, float) for s in scores_by_task])
    samples = _stratified_resamples(scores_by_task, resamples, seed)
    profile = (pooled[None, :] > taus[:, None]).mean(1)
    boot = (samples[:, None, :] > taus[None, :, None]).mean(2)
    low, high = np.percentile(boot, [100 * (1 - CONFIDENCE) / 2, 100 * (1 + CONFIDENCE) / 2], axis=0)
    return profile, low, high
