"""The continuous suite's own sections: the baseline at its field's standard, the regret's scale beside the discrete
lander's, and the regret's alpha sweep with its options (its verdicts read once the report's family is adjusted)."""

import csv
import os

import numpy as np

from experiments.plots import errorbar, finish, pyplot, reference_band
from experiments.stats import smallest_p
from experiments.studies import cell_like
from experiments.suites import CONTINUOUS_ALPHAS, REGRET_OPTIONS, ROOT, SUITE_TASKS
from experiments.tables import fmt_mean_std, fmt_p, table


# ---------------------------------------------------------------- the continuous regret


def regret_scale(ctx) -> list:
    """mean(alpha * charged regret) / mean |r| at the first and the last update: the score's size beside the reward's, for the
    continuous tasks and, beside them, the discrete LunarLander's (its PRM runs at alpha 1, from the paper grid)."""
    cells = [(c.task.name, c.key, c.label, ctx.cell_rows(c)) for c in ctx.cells if c.method == "prm" and c.alpha == 1.0]
    paper = os.path.join(ROOT, "results", "paper", "runs.csv")  # the discrete lander's PRM, beside (committed by the paper suite)
    if os.path.exists(paper):
        with open(paper, newline="") as f:
            discrete = [{k: float(v) if k.endswith(("_start", "_end", "agreement")) else v for k, v in r.items()}
                        for r in csv.DictReader(f) if r["cell"] == "prm"]
        cells += [("LunarLander-v3", "prm", "PPO + PRM (regret), discrete, the paper suite's runs", discrete)] if discrete else []
    rows = []
    for task, key, label, rs in cells:
        if not rs or "score_start" not in rs[0]:
            continue
        start = np.mean([-r["score_start"] / r["abs_reward_start"] for r in rs])
        end = np.mean([-r["score_end"] / r["abs_reward_end"] for r in rs])
        ctx.values[f"scale:{task}:{key}"] = f"{start:.2f} at the start, {end:.2f} at the end"
        late = np.mean([r.get("teacher_better_share", r.get("teacher_agreement", np.nan)) for r in rs])
        rows.append([task, label, f"{np.mean([r['regret_start'] for r in rs]):.3f}",
                     f"{np.mean([r['abs_reward_start'] for r in rs]):.3f}", f"{start:.2f}", f"{end:.2f}", f"{late:.2f}"])
    return ["## The regret's scale", "",
            "The score PRM charges against the reward it adds to: mean(alpha * regret) / mean |r| over a rollout (alpha 1; with "
            "--regret-normalize the charged regret is the regret over its running std), at the first and the last update, the mean over "
            "seeds. Last column: continuous, the share of steps where the teacher's critic rates mu(s) above the action charged; "
            "discrete, the share where the student took the teacher's greedy action.", "",
            *table(["task", "method", "regret, first rollout", "mean |r|, first rollout", "ratio at the start", "ratio at the end",
                    "teacher better / agreement, late"], rows)]


def regret_sweep(ctx) -> list:
    rows, lines, found, sizes = [], [], [], set()  # found: each comparison with PPO, read once the family is adjusted
    plt = pyplot()
    tasks = [t for t in SUITE_TASKS[ctx.args.suite] if cell_like(ctx, method="prm", task=t)]
    if not tasks:  # no PRM cell ran (--methods without prm)
        return []
    fig, axes = plt.subplots(1, len(tasks), figsize=(5.6 * len(tasks), 4.6), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        ppo = cell_like(ctx, method="ppo", task=task, flags=())
        for name, options in REGRET_OPTIONS.items():
            values = []
            for a in CONTINUOUS_ALPHAS:
                cell = cell_like(ctx, method="prm", task=task, alpha=a, flags=options)
                values.append(ctx.finals(cell) if cell else np.array([]))
                if cell:
                    token = ctx.compare(cell, ppo) if ppo else "–"
                    ctx.values[f"sweep:{task.name}:{name or 'sampled'}:{a:g}"] = fmt_mean_std(ctx.finals(cell))
                    ctx.values[f"sweep:{task.name}:{name or 'sampled'}:{a:g}:vs:ppo"] = token
                    charged = {"": "sampled action", "mean": "mean action", "norm": "sampled, normalised"}[name]
                    rows.append([task.name, charged, f"{a:g}", len(ctx.finals(cell)), fmt_mean_std(ctx.finals(cell)), token])
                    if ppo:  # with PPO's final return on the same seeds, for the best cell's comparison by mean
                        alone = {r["seed"]: r["eval_final_return"] for r in ctx.cell_rows(ppo)}
                        same = np.mean([alone[r["seed"]] for r in ctx.cell_rows(cell) if r["seed"] in alone])
                        found.append((task.name, f"alpha {a:g} ({charged})", ctx.finals(cell), token, same))
                    sizes |= {len(ctx.finals(cell))} if (a, name) != (ctx.args.alpha, "") else set()
            errorbar(ax, list(CONTINUOUS_ALPHAS), values, label={"": "charged on the action sent", "mean": "on the mean action",
                                                                 "norm": "normalised by its std"}[name])
        reference_band(ax, ctx.finals(ppo) if ppo else np.array([]), "PPO alone")
        ax.set_xscale("log")
        ax.set_title(task.name, fontsize=10)
        ax.set_xlabel("alpha")
        ax.set_ylabel("student-alone final return, deterministic")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    finish(fig, ctx, "regret_sweep.png")
    ctx.finishers.append(lambda: sweep_verdicts(ctx, found))
    ctx.values["sweep:alphas"] = f"{min(CONTINUOUS_ALPHAS):g} to {max(CONTINUOUS_ALPHAS):g}"
    ctx.values["sweep:seeds"] = " or ".join(str(n) for n in sorted(sizes))
    ctx.values["sweep:smallest_p"] = fmt_p(smallest_p(min(sizes), ctx.seeds)) if sizes else "–"
    return ["## The continuous regret at other operating points", "",
            "PRM with the continuous regret at each alpha, charged on the action the env received (as it was), on the policy's mean "
            "action (--regret-action mean: no exploration noise charged), or divided by its running std (--regret-normalize), each "
            "against PPO alone on the same task (at every seed); the sweep's cells ran on the suite's first seeds (the table gives how "
            "many), the base cell (alpha 1, charged on the action sent) on every seed. The smallest p such a cell can give against "
            f"PPO's runs is {ctx.values['sweep:smallest_p']}: with Holm over the report, a sweep cell's 'not distinguishable' is weak "
            "evidence either way.", "",
            *table(["task", "regret", "alpha", "seeds", "final return, deterministic", "against PPO"], rows), "",
            "![final return against alpha, each way of charging the regret](regret_sweep.png)"] + lines


def sweep_verdicts(ctx, found: list):
    """Per task: which of the sweep's cells end above PPO, how many below, and the best by mean (after the Holm adjustment)."""
    for task in dict.fromkeys(t for t, *_ in found):
        cells = [(label, finals, ctx.family.items[int(token[1:-1])], same) for t, label, finals, token, same in found if t == task]
        above = [label for label, _, item, _ in cells if item["p_holm"] < 0.05 and item["poi"] > 0.5]
        below = [label for label, _, item, _ in cells if item["p_holm"] < 0.05 and item["poi"] < 0.5]
        best = max(cells, key=lambda c: np.mean(c[1]))
        ctx.values[f"sweep:{task}:above"] = ", ".join(above) or "none"
        ctx.values[f"sweep:{task}:counts"] = (f"{len(above)} of its {len(cells)} cells end above PPO, {len(below)} below, "
                                              f"{len(cells) - len(above) - len(below)} not distinguishable from it")
        ctx.values[f"sweep:{task}:best"] = f"{best[0]}, {fmt_mean_std(best[1])} over {len(best[1])} seeds, PPO {best[3]:.1f} on them"


def normalised_baseline(ctx) -> list:
    """PPO on each continuous task at its field's standard (observation and reward normalisation): its final return and how
    much of the returns' variance its critic explains late in training (the mean over the last fifth of its updates)."""
    rows = []
    for task in SUITE_TASKS[ctx.args.suite]:
        ppo = cell_like(ctx, method="ppo", task=task, flags=())
        if ppo is None:
            continue
        rs = ctx.cell_rows(ppo)
        explained = [r.get("explained_variance", np.nan) for r in rs]
        ctx.values[f"baseline:{task.name}:final"] = fmt_mean_std(ctx.finals(ppo))
        ctx.values[f"baseline:{task.name}:explained"] = f"{np.nanmean(explained):.2f} (lowest seed {np.nanmin(explained):.2f})"
        rows.append([task.name, fmt_mean_std(ctx.finals(ppo)), fmt_mean_std(ctx.finals(ppo, "sampled")),
                     ctx.values[f"baseline:{task.name}:explained"]])
    return ["## The baseline at its field's standard", "",
            "`ppo_continuous.py` normalises observations and rewards as CleanRL does (running mean and std, clipped at 10; the reward "
            "by the std of its discounted sum, after any shaping), so every method's learner sees one scale; returns stay raw. "
            "Explained variance: 1 - Var(returns - values) / Var(returns) of each update's batch, the mean over the last fifth of "
            "a run's updates, then over seeds.", "",
            *table(["task", "PPO, final return, deterministic", "sampled", "critic's explained variance, late"], rows)]
