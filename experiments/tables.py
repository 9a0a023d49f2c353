"""Formatters of report cells and the one table builder every report section uses."""

import numpy as np


def table(header: list, rows: list) -> list:
    """A markdown table: a header row, its rule, a row a list of cells."""
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + ["| " + " | ".join(map(str, row)) + " |" for row in rows]


def per_seed(values, digits: int = 1) -> str:
    return ", ".join(f"{x:.{digits}f}" for x in values)


def fmt_ci(low: float, high: float, digits: int = 2) -> str:
    """[low, high]; one that has shrunk to a point says so: the resamples could not vary (every run of one
    method above every run of the other, say), so it is no measure of uncertainty."""
    if not (np.isfinite(low) and np.isfinite(high)):
        return "[n/a: fewer than 2 runs]"
    text = f"[{low:.{digits}f}, {high:.{digits}f}]"
    return text + " (degenerate)" if low == high else text


def fmt_mean_std(values, digits: int = 1) -> str:
    """Mean ± sample std (ddof=1) over seeds."""
    values = np.asarray(values, float)
    values = values[np.isfinite(values)]
    if len(values) < 2:
        return f"{values[0]:.{digits}f} (one run)" if len(values) else "n/a"
    return f"{values.mean():.{digits}f} ± {values.std(ddof=1):.{digits}f}"


def fmt_p(p: float) -> str:
    if not np.isfinite(p):
        return "n/a"
    return f"{p:.3f}" if p >= 0.001 else f"{p:.1e}"


def fmt_count(value: float, scale: float, unit: str) -> str:
    return f"{value / scale:.0f}{unit}"


def fmt_solve(rows: list, key: str, solved_key: str, scale: float = 1.0, unit: str = "") -> str:
    """A time to solve over seeds. All solved: mean ± sample std (n/n). Some censored: a bound, with no ±: k/n solved, the
    solved runs' mean, the others censored at their runs' end. None solved: censored at the runs' end."""
    values = np.array([r[key] for r in rows], float)
    solved = np.array([bool(r[solved_key]) for r in rows])
    n, k = len(rows), int(solved.sum())
    if k == n:
        spread = f" ± {values.std(ddof=1) / scale:.0f}{unit}" if n > 1 else ""
        return f"{values.mean() / scale:.0f}{unit}{spread} ({n}/{n})"
    censored_at = fmt_count(values[~solved].max(), scale, unit)
    if k == 0:
        return f"0/{n} solved (censored at {censored_at})"
    return f"{k}/{n} solved, those at {values[solved].mean() / scale:.0f}{unit}; the rest censored at {censored_at}"


def fmt_rate(rate: float | None) -> str:
    return "–" if rate is None else f"{rate:.2f}"


def fmt_teacher_test(teacher: dict, digits: int) -> str:
    """A teacher's own test return: mean ± std over its test episodes (experiments.collect.teacher_info)."""
    return f"{teacher['mean']:.{digits}f} ± {teacher['std']:.{digits}f}"


def fmt_teacher_cost(teacher: dict) -> str:
    """Every env step the teacher took, a lower bound where its file does not record them all."""
    return f"{'≥' if teacher['cost_is_bound'] else ''}{teacher['cost']:,}"


def fmt_comparison(item: dict, alpha: float = 0.05) -> str:
    """P(X > Y) [CI], the exact p and its Holm-adjusted value. Unless the adjusted p is below alpha the pair is said to be
    not distinguishable: the data fail to tell them apart, which is not evidence that they are alike."""
    core = fmt_stats(item)
    return core if item["p_holm"] < alpha else f"not distinguishable ({core})"


def fmt_stats(item: dict) -> str:
    """A comparison's numbers alone, P(X > Y) [CI], the exact p and its Holm-adjusted value: beside a verdict's own words."""
    low, high = item["ci"]
    return f"P = {item['poi']:.2f} {fmt_ci(low, high)}, p = {fmt_p(item['p'])} (Holm {fmt_p(item['p_holm'])})"


def verdict(item: dict, x: str, y: str, alpha: float = 0.05) -> str:
    """One phrase the data support: X above Y, below it, or not distinguishable from it (Holm-adjusted p against alpha)."""
    if item["p_holm"] >= alpha:
        return f"{x} is not distinguishable from {y}"
    return f"{x} ends {'above' if item['poi'] > 0.5 else 'below'} {y}"
