"""The reports' figures (matplotlib on the file-only Agg backend): bands of mean ± sample std over seeds."""

import os

import numpy as np

from common.evaluate import read_evaluations
from common.metrics import read_episodes
from common.outputs import write_with
from experiments.collect import moving_average
from experiments.suites import COLORS, task_threshold


def pyplot():
    """matplotlib.pyplot on the file-only Agg backend (no display needed), imported only when a figure is drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_band(ax, x, curves: list, method: str, label: str):
    """Mean ± sample std over seeds of curves sampled at x; a method without a colour of its own gets matplotlib's next one."""
    stacked = np.stack(curves)
    mean, std = stacked.mean(0), (stacked.std(0, ddof=1) if len(stacked) > 1 else np.zeros(stacked.shape[1]))
    line, = ax.plot(x, mean, color=COLORS.get(method), label=label)
    ax.fill_between(x, mean - std, mean + std, color=line.get_color(), alpha=0.2)


def student_alone_band(ax, ctx, cell):
    """A cell's deterministic student-alone evaluations by env steps (each evaluation's mean), over its seeds."""
    folders = [run.folder(ctx.runs_dir) for run in ctx.runs if run.cell == cell]
    curves = [read_evaluations(folder) for folder in folders if os.path.exists(folder)]
    curves = [c for c in curves if c]
    # the evaluation steps every run has (JSRL's seeds make their final one where each spent its budget)
    steps = np.array(sorted(set.intersection(*(set(c) for c in curves)))) if curves else []
    if len(steps):
        plot_band(ax, steps, [np.array([c[s].mean() for s in steps]) for c in curves], cell.method, cell.label)


def training_band(ax, ctx, cell, grid: np.ndarray):
    curves = []
    for run in ctx.runs:
        if run.cell == cell and os.path.exists(os.path.join(run.folder(ctx.runs_dir), "episodes.csv")):
            episodes = read_episodes(run.folder(ctx.runs_dir))
            ma = moving_average(episodes["return"], ctx.args.window)
            if len(ma):
                curves.append(np.interp(grid, episodes["global_step"][ctx.args.window - 1:], ma, left=np.nan, right=np.nan))
    if curves:
        plot_band(ax, grid, curves, cell.method, cell.label)


def finish(fig, ctx, name: str):
    """The figure saved as name in the report's folder (replacing one only as the report may: ctx.replace) and closed."""
    fig.tight_layout()
    write_with(os.path.join(ctx.args.out_dir, name), lambda tmp: fig.savefig(tmp, dpi=100, metadata={"Software": None}), ctx.replace)
    pyplot().close(fig)


def task_figure(ctx, tasks: list, draw, ylabel: str, path: str):
    """One panel per task, each cell of the task's base drawn by draw(ax, cell); the threshold dashed."""
    plt = pyplot()
    fig, axes = plt.subplots(1, len(tasks), figsize=(5.6 * len(tasks), 4.6), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        for cell in ctx.base(task):
            draw(ax, cell)
        threshold = task_threshold(task, ctx.args)
        ax.axhline(threshold, color="teal", linestyle="--", label=f"solved ({threshold:g})")
        ax.set_title(task.name, fontsize=10)
        ax.set_xlabel("environment steps (the student's)")
        ax.set_ylabel(ylabel)
        ax.xaxis.set_major_formatter(lambda x, _: f"{x / 1000:.0f}k")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize=7)
    fig.suptitle(f"mean ± sample std over {ctx.seeds} seeds", fontsize=9)
    finish(fig, ctx, path)


def plot_student_alone(ctx, tasks: list, path: str):
    task_figure(ctx, tasks, lambda ax, cell: student_alone_band(ax, ctx, cell), "raw return of the student alone, deterministic", path)


def plot_curves(ctx, tasks: list, path: str):
    grid = np.linspace(0, ctx.args.total_timesteps, 200)
    task_figure(ctx, tasks, lambda ax, cell: training_band(ax, ctx, cell, grid),
                f"training episodes' raw return, {ctx.args.window}-episode moving average", path)


def errorbar(ax, x, values: list, **kw):
    means = [v.mean() if len(v) else np.nan for v in values]
    stds = [v.std(ddof=1) if len(v) > 1 else 0.0 for v in values]
    ax.errorbar(x, means, yerr=stds, capsize=3, marker="o", **kw)


def reference_band(ax, values: np.ndarray, label: str, color: str = "tab:blue"):
    """A horizontal band: mean ± sample std of a reference's final returns (PPO alone, say)."""
    if len(values):
        std = values.std(ddof=1) if len(values) > 1 else 0.0
        ax.axhspan(values.mean() - std, values.mean() + std, color=color, alpha=0.15)
        ax.axhline(values.mean(), color=color, label=label)
