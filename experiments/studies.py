"""The sections only some suites declare: PRM's alpha beside 1, the cells beside the ranking, the teacher study (strength,
cost, matched budget, alpha), the controls that take PRM apart and the tuning study (the continuous suite's: experiments/continuous.py)."""

import json
import os

import numpy as np

from common.evaluate import read_evaluations
from experiments.collect import break_even, return_at_budget
from experiments.plots import errorbar, finish, plot_band, pyplot, reference_band
from experiments.suites import (ALPHAS, CONTROLS, EVAL_INTERVAL, LUNAR, ROOT, SUITE_TASKS, suite_home, WEAK_ALPHAS,
                                WEAK_RUNG, Cell,
                                ladder_teacher, shipped_teacher, study_teachers, teacher_label)
from experiments.tables import fmt_mean_std, fmt_rate, fmt_teacher_cost, fmt_teacher_test, per_seed, table


def cell_like(ctx, teacher="default", **changes):
    """The planned cell with runs that matches changes (method, task, alpha, flags, steps) and teacher (a file; None: the
    task's shipped one), or None."""
    for cell in ctx.cells:
        same_teacher = teacher == "default" or cell.teacher_file == (teacher or shipped_teacher(cell.task)) or not cell.spec.uses_teacher
        if same_teacher and all(getattr(cell, k) == v for k, v in changes.items()) and ctx.cell_rows(cell):
            return cell
    return None


def alpha_beside_one(ctx) -> list:
    """PRM at the other alphas the suite runs, beside alpha 1 and PPO, per task."""
    rows = []
    for task in SUITE_TASKS[ctx.args.suite]:
        ppo, base = cell_like(ctx, method="ppo", task=task, flags=()), cell_like(ctx, method="prm", task=task, alpha=1.0, flags=())
        for cell in [c for c in ctx.cells if c.task == task and c.method == "prm" and c.alpha != 1.0 and not c.flags and ctx.cell_rows(c)]:
            finals, key = ctx.finals(cell), f"{task.name}:{cell.key}"
            ctx.values[key + ":final"] = fmt_mean_std(finals)
            ctx.values[key + ":vs:ppo"] = ctx.compare(cell, ppo) if ppo else "–"
            ctx.values[key + ":vs:prm"] = ctx.compare(cell, base) if base else "–"
            rows.append([task.name, f"{cell.alpha:g}", fmt_mean_std(finals), ctx.values[key + ":vs:ppo"], ctx.values[key + ":vs:prm"],
                         per_seed(finals)])
    if not rows:
        return []
    return ["## PRM's alpha", "", "PRM (regret) with r - alpha * regret at another alpha, against PPO alone and against alpha 1.", "",
            *table(["task", "alpha", "final return, deterministic", "against PPO", "against alpha 1", "per seed"], rows)]


def variants(ctx) -> list:
    """Each cell beside the ranking (PRM at another alpha or with an option, a method with the mid teacher), against PPO alone
    and against its own method's ranked cell (alpha 1, the shipped teacher)."""
    rows = []
    for task in SUITE_TASKS[ctx.args.suite]:
        ranked = ctx.base(task)
        ppo = next((c for c in ranked if c.method == "ppo"), None)
        for cell in [c for c in ctx.cells if c.task == task and c not in ranked and ctx.cell_rows(c)]:
            own = next((c for c in ranked if c.method == cell.method), None)
            finals, key = ctx.finals(cell), f"{task.name}:{cell.key}"
            teacher = ctx.teachers[cell.teacher_file]
            ctx.values[key + ":final"] = fmt_mean_std(finals)
            ctx.values[key + ":vs:ppo"] = ctx.compare(cell, ppo) if ppo else "–"
            ctx.values[key + ":vs:own"] = ctx.compare(cell, own) if own else "–"
            rows.append([task.name, cell.label, f"`{cell.teacher_file}` ({teacher['mean']:.1f}, solved {fmt_rate(teacher['solved_rate'])})",
                         fmt_mean_std(finals), ctx.values[key + ":vs:ppo"], ctx.values[key + ":vs:own"], per_seed(finals)])
    if not rows:
        return []
    return ["## Beside the ranking: PRM's other weights and the mid teacher", "",
            "Each cell against PPO alone and against its own method's ranked cell (alpha 1, the shipped teacher). The mid teacher "
            "is a snapshot of the shipped teacher's own training run, tested as it was.", "",
            *table(["task", "cell", "teacher (its test return, solved rate)", "final return, deterministic", "against PPO",
                    "against its ranked cell", "per seed"], rows)]


# ---------------------------------------------------------------- the teacher study


def study_teacher_rows(ctx) -> list:
    """The study's teachers, weakest first, each with its two costs. A ladder rung is an online snapshot no validation
    chose: its cost is its training steps, with every env step up to it 'as counted' (the conservative one). The shipped
    teacher was chosen by validation, so its cost is training plus validation. Tests are measurements, charged to no one,
    as the student's evaluations are not; 'as counted' charges them."""
    rows = []
    for path in study_teachers():
        t = ctx.teachers.get(path)
        if t is None:
            continue
        with open(os.path.join(ROOT, os.path.splitext(path)[0] + ".json")) as f:
            cost = json.load(f)["cost"]
        chosen = path == shipped_teacher(LUNAR)
        lead = cost["train_env_steps"] + (cost["validation_env_steps"] if chosen else 0)
        rows.append(dict(t, label=teacher_label(path), lead=lead, chosen=chosen))
    return sorted(rows, key=lambda t: t["mean"])


def teacher_cell(ctx, method: str, teacher: dict):
    """The study's cell of a teacher-using method with one of its teachers, at the suite's alpha and student steps."""
    return cell_like(ctx, method=method, task=LUNAR, alpha=ctx.args.alpha, teacher=None if teacher["chosen"] else teacher["path"], flags=(),
                     steps=ctx.args.total_timesteps)


def study_teachers_table(ctx) -> list:
    rows = [[t["label"], f"`{t['path']}`", f"{t['train_steps']:,}", f"{t['mean']:.1f} ± {t['std']:.1f} ({t['episodes']} episodes)",
             f"{t['solved_rate']:.2f}", f"{t['lead']:,}" + (" (training + the validation that chose it)" if t["chosen"] else " (training)"),
             f"{t['cost']:,}"] for t in study_teacher_rows(ctx)]
    for t in study_teacher_rows(ctx):
        ctx.values[f"teacher:{t['label']}"] = f"{t['mean']:.1f}"
    return ["## The teachers", "",
            "Rungs of one DQN run (`teachers/ladder/`: the online network at that step, which no validation chose) and the shipped "
            "teacher (a separate run's best validated network). **Cost** is what making it took: a rung's training steps; the "
            "shipped teacher's training and the validation episodes that chose it. Test episodes are measurements, charged to "
            "no one, as the student's own evaluations are not. **As counted** charges every env step up to the teacher, its "
            "JSON's count: every validation and test so far, the earlier rungs' included (the conservative cost).", "",
            *table(["teacher", "file", "training steps", "test return", "solved rate", "cost", "as counted"], rows)]


def strength(ctx) -> list:
    ppo = cell_like(ctx, method="ppo", task=LUNAR, steps=ctx.args.total_timesteps, flags=())
    users = [m for m in ctx.args.methods if m != "ppo"]
    teachers = study_teacher_rows(ctx)
    rows, seeds = [], []
    for t in teachers:
        cells = [teacher_cell(ctx, m, t) for m in users]
        row = [f"{t['label']} ({t['mean']:.1f})"]
        for m, cell in zip(users, cells):
            if cell is None:
                row.append("–")
                continue
            key = f"strength:{t['label']}:{m}"
            ctx.values[key] = fmt_mean_std(ctx.finals(cell))
            ctx.values[key + ":vs:ppo"] = ctx.compare(cell, ppo) if ppo else "–"
            row.append(f"{ctx.values[key]}; {ctx.values[key + ':vs:ppo']}")
        rows.append(row)
        seeds.append([t["label"]] + [per_seed(ctx.finals(c)) if c else "–" for c in cells])
    ppo_finals = ctx.finals(ppo) if ppo else np.array([])
    ctx.values["strength:ppo"] = fmt_mean_std(ppo_finals)
    plot_strength(ctx, teachers, users, ppo_finals)
    return ["## 1. The student's final return against the teacher's strength", "",
            f"Final return: the student alone, deterministic, after {ctx.args.total_timesteps:,} env steps, each against PPO alone at the "
            f"same steps ({fmt_mean_std(ppo_finals)}).", "",
            *table(["teacher (test return)", *(Cell(m, LUNAR, 1).label for m in users)], rows), "", "Per seed:", "",
            *table(["teacher", *users], seeds), "", "![final return against the teacher's test return](strength.png)"]


def plot_strength(ctx, teachers, users, ppo_finals):
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.8))
    for m in users:
        values = []
        for t in teachers:
            cell = teacher_cell(ctx, m, t)
            values.append(ctx.finals(cell) if cell else np.array([]))
        errorbar(ax, [t["mean"] for t in teachers], values, label=Cell(m, LUNAR, 1).label)
    reference_band(ax, ppo_finals, "PPO alone")
    ax.set_xlabel("teacher's test return")
    ax.set_ylabel("student-alone final return, deterministic")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    finish(fig, ctx, "strength.png")


def long_ppo(ctx):
    return cell_like(ctx, method="ppo", task=LUNAR, steps=ctx.args.matched_budget_steps, flags=())


def budget(ctx) -> list:
    """Each teacher-using cell against PPO alone given the same env steps: PPO's 1M-step runs read at the budget."""
    long = long_ppo(ctx)
    if long is None:
        return []
    evaluations = [read_evaluations(run.folder(ctx.runs_dir)) for run in ctx.runs if run.cell == long]
    student = ctx.args.total_timesteps
    interval = int(np.diff(sorted(evaluations[0]))[0]) if len(evaluations[0]) > 1 else EVAL_INTERVAL
    rows, points = [], []
    for t in study_teacher_rows(ctx):
        for m in [m for m in ctx.args.methods if m != "ppo"]:
            cell = teacher_cell(ctx, m, t)
            if cell is None:
                continue
            row = [t["label"], cell.label, fmt_mean_std(ctx.finals(cell))]
            for name, cost in (("cost", t["lead"]), ("as counted", t["cost"])):
                reads = [return_at_budget(e, student + cost) for e in evaluations]
                ppo_at = np.array([v for v, _ in reads])
                censored = any(c for _, c in reads)
                token = (ctx.family.add(ctx.finals(cell), ppo_at, f"{cell.label} ({t['label']}) vs PPO alone at its budget ({name})")
                         if np.isfinite(ppo_at).all() else "n/a: fewer than 3 evaluations of PPO alone by then")
                ctx.values[f"budget:{t['label']}:{m}:{name}"] = token
                row += [f"{'≥' if censored else ''}{student + cost:,}", fmt_mean_std(ppo_at), token]
            rows.append(row)
            points.append((m, cell, student + t["lead"], t["label"]))
    plot_budget(ctx, evaluations, points)
    return ["## 2. Matched budget: the same env steps spent on PPO alone", "",
            f"Budget: the student's {student:,} env steps plus the teacher's cost. PPO alone at that budget: its return as it stood "
            f"there, the mean of its last 3 evaluations made at or before the budget (the last up to {interval - 1:,} steps before it: "
            f"evaluations come every {interval:,} steps), over the seeds of its "
            f"{ctx.args.matched_budget_steps:,}-step runs. `≥` marks a budget past those runs' end: PPO alone is read at its end, with "
            "fewer env steps than the method used. One teacher per row, one student budget: what these say is about these "
            "teachers.", "",
            *table(["teacher", "method", "final return", "budget (cost)", "PPO alone at it", "method against PPO alone",
                    "budget (as counted)", "PPO alone at it", "method against PPO alone"], rows),
            "", "![return against total env steps, the teacher's included](budget.png)", ""] + break_even_table(ctx, evaluations)


def break_even_table(ctx, evaluations: list) -> list:
    """In means over seeds: where PPO alone's curve first reaches each cell's mean final return, and from where it stays."""
    steps = sorted(evaluations[0])
    curve = [(s, np.mean([return_at_budget(e, s)[0] for e in evaluations])) for s in steps]  # NaN before 3 evaluations
    student, end = ctx.args.total_timesteps, steps[-1]
    rows = []
    for t in study_teacher_rows(ctx):
        for m in [m for m in ctx.args.methods if m != "ppo"]:
            cell = teacher_cell(ctx, m, t)
            if cell is None:
                continue
            target = ctx.finals(cell).mean()
            first, settled = break_even(curve, target)

            def as_cost(step, what):
                if step is None:
                    return f"none within its {end:,} steps" if what == "first" else f"does not stay there to its end ({end:,})"
                return "within the student's own steps" if step <= student else f"{step - student:,}"

            rows.append([t["label"], cell.label, f"{target:.1f}", "never" if first is None else f"{first:,}",
                         "never" if settled is None else f"{settled:,}", as_cost(first, "first"), as_cost(settled, "settled"),
                         f"{t['lead']:,} ({t['cost']:,})"])
    return ["Break-even, in means over seeds: PPO alone's mean return (read as above at each of its evaluations) first reaches each "
            "cell's mean final return at the first step below, and stays at or above it from the second on. Minus the student's "
            "steps they bound the teacher's cost: a teacher cheaper than the first leaves the method ahead in mean at its budget, "
            "one dearer than the second leaves PPO alone ahead; in between PPO's noisy curve crosses the value more than once. The "
            "comparisons above, not these means, say what the data support.", "",
            *table(["teacher", "method", "final return (mean)", "PPO alone first there", "and stays from",
                    "teacher cheaper than this: method ahead",
                    "dearer than this: PPO ahead", "teacher's cost (as counted)"], rows)]


def plot_budget(ctx, evaluations: list, points: list):
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.8))
    steps = np.array(sorted(evaluations[0]))
    curves = [np.array([return_at_budget(e, s)[0] for s in steps]) for e in evaluations]
    keep = np.isfinite(curves[0])
    plot_band(ax, steps[keep], [c[keep] for c in curves], "ppo", "PPO alone (mean of its last 3 evaluations)")
    for m in dict.fromkeys(p[0] for p in points):
        mine = [p for p in points if p[0] == m]
        errorbar(ax, [p[2] for p in mine], [ctx.finals(p[1]) for p in mine], linestyle="none",
                 label=f"{mine[0][1].label} (teacher's cost + student)")
    ax.set_xlabel("env steps in all: the student's plus the teacher's cost")
    ax.set_ylabel("student-alone return, deterministic")
    ax.xaxis.set_major_formatter(lambda x, _: f"{x / 1000:.0f}k")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    finish(fig, ctx, "budget.png")


def study_alpha(ctx) -> list:
    ppo = cell_like(ctx, method="ppo", task=LUNAR, steps=ctx.args.total_timesteps, flags=())
    sweeps = [(None, "shipped", ALPHAS), (ladder_teacher(WEAK_RUNG), teacher_label(ladder_teacher(WEAK_RUNG)), WEAK_ALPHAS)]
    rows, series = [], []
    for teacher, label, alphas in sweeps:
        values = []
        for a in alphas:
            cell = cell_like(ctx, method="prm", task=LUNAR, alpha=a, teacher=teacher, flags=(), steps=ctx.args.total_timesteps)
            values.append(ctx.finals(cell) if cell else np.array([]))
            if cell:
                ctx.values[f"alpha:{label}:{a:g}"] = fmt_mean_std(ctx.finals(cell))
                ctx.values[f"alpha:{label}:{a:g}:vs:ppo"] = ctx.compare(cell, ppo) if ppo else "–"
                rows.append([label, f"{a:g}", fmt_mean_std(ctx.finals(cell)), ctx.values[f"alpha:{label}:{a:g}:vs:ppo"],
                             per_seed(ctx.finals(cell))])
        series.append((label, alphas, values))
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.8))
    for label, alphas, values in series:
        errorbar(ax, list(alphas), values, label=f"PRM, teacher {label}")
    reference_band(ax, ctx.finals(ppo) if ppo else np.array([]), "PPO alone")
    ax.set_xscale("log")
    ax.set_xlabel("alpha (reward r - alpha * regret)")
    ax.set_ylabel("student-alone final return, deterministic")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    finish(fig, ctx, "alpha.png")
    return ["## 3. PRM's alpha", "", "PRM (regret) with r - alpha * regret, every other flag the paper's, against PPO alone.", "",
            *table(["teacher", "alpha", "final return", "against PPO", "per seed"], rows), "", "![final return against alpha](alpha.png)"]


# ---------------------------------------------------------------- the controls


def controls(ctx) -> list:
    """Per task: PPO, PBRS and PRM beside the controls that take PRM's reward apart (PRM = (1 + alpha) r + alpha PBRS + alpha delta)."""
    lines = ["## Taking PRM apart", "",
             "With Phi = max_a Q and the teacher's residual on the transition taken, delta = Q(s, a) - r - gamma Phi(s'), -regret(s, a) = "
             "Q(s, a) - Phi(s) = r + gamma Phi(s') - Phi(s) + delta, so PRM at alpha trains on (1 + alpha) r + alpha PBRS(Phi) + alpha "
             "delta, and a Bellman-consistent teacher's delta is zero in expectation. "
             "At alpha 1: PBRS with the reward times 2 is PRM with delta taken out; PRM with its reward halved, (r - regret) / 2, "
             "is PRM at the env reward's own scale; PPO with the reward times 2 is the scale alone. The reward scale matters to PPO "
             "even with normalised advantages: it sets the value loss's share of the clipped gradient."]
    for task in SUITE_TASKS[ctx.args.suite]:
        named = {"ppo": cell_like(ctx, method="ppo", task=task, flags=()), "pbrs": cell_like(ctx, method="pbrs", task=task, flags=()),
                 "prm": cell_like(ctx, method="prm", task=task, alpha=1.0, flags=())}
        for key, (method, flags, alpha, _) in CONTROLS.items():
            named[key] = cell_like(ctx, method=method, task=task, flags=flags, alpha=alpha)
        if any(c is None for c in named.values()):
            continue
        pairs = [("prm", "ppo", "PRM against PPO"), ("prm", "pbrs__reward-scale2", "PRM against PBRS x 2: alpha delta"),
                 ("prm", "prm__reward-scale0.5", "PRM against PRM / 2: PRM's reward scale"),
                 ("pbrs__reward-scale2", "pbrs", "PBRS x 2 against PBRS: the scale, with the shaping"),
                 ("ppo__reward-scale2", "ppo", "PPO x 2 against PPO: the scale alone"), ("pbrs", "ppo", "PBRS against PPO: the shaping")]
        rows = [[named[k].label, fmt_mean_std(ctx.finals(named[k])), per_seed(ctx.finals(named[k]))] for k in named]
        comparisons = []
        for x, y, what in pairs:
            token = ctx.compare(named[x], named[y])
            ctx.values[f"controls:{task.name}:{x}:vs:{y}"] = token
            comparisons.append([what, token])
        for k in named:
            ctx.values[f"controls:{task.name}:{k}"] = fmt_mean_std(ctx.finals(named[k]))
        lines += ["", f"### {task.name}", "", *table(["cell", "final return, deterministic", "per seed"], rows), "",
                  *table(["comparison", "P(first > second), exact p"], comparisons)]
    return lines + residual(ctx)


def residual(ctx) -> list:
    path = os.path.join(suite_home(ctx.args.suite), "residual.json")
    if not os.path.exists(path):
        return ["", "The teacher's Bellman residual: not measured yet (`python -m experiments.residual`)."]
    with open(path) as f:
        measured = json.load(f)
    rows = []
    for entry in measured["rows"]:
        rows.append([entry["env_id"], entry["policy"], f"{entry['transitions']:,}", f"{entry['gamma']:g}", f"{entry['mean']:.3f}",
                     f"{entry['std']:.3f}", f"{entry['mean_abs']:.3f}", f"{entry['mean_learner_gamma']:.3f}",
                     f"{entry['mean_abs_reward']:.3f}",
                     f"{entry['mean_abs_regret']:.3f}"])
        ctx.values[f"residual:{entry['env_id']}:{entry['policy']}"] = f"{entry['mean']:.3f} ± {entry['std']:.3f}"
        ctx.values[f"residual:{entry['env_id']}:{entry['policy']}:abs_reward"] = f"{entry['mean_abs_reward']:.3f}"
        ctx.values[f"residual:{entry['env_id']}:{entry['policy']}:learner"] = f"{entry['mean_learner_gamma']:.3f}"
    return ["", "### The teacher's Bellman residual", "",
            "delta = Q(s, a) - r - gamma max_a' Q(s', a') (gamma the teacher's own; 0 after termination) on non-terminal and terminal "
            f"transitions of episodes with held-out seeds, acted by the policies named (`{measured['command']}`): the part of "
            "-regret that is not shaping, beside the reward's and the regret's own size.", "",
            *table(["task", "episodes acted by", "transitions", "teacher's gamma", "mean delta", "std", "mean |delta|",
                    "mean delta, the learner's gamma 0.99", "mean |r|", "mean regret"], rows)]


# ---------------------------------------------------------------- tuned against default


FINISHED = ("COMPLETE", "PRUNED", "FAIL")  # the trial states tune.py counts towards --n-trials (a STOPPED one is replaced)


def load_tuned(args) -> dict:
    """Each method's best trial from its tune.py summary in the report's folder: method -> {flag: value}."""
    from common.cli import UserError
    from experiments.suites import TUNING_SPACES

    tuned, budgets = {}, {}
    for method in [m for m in args.methods if m in TUNING_SPACES]:  # a peer with no space (SB3's PPO) runs at its defaults
        path = os.path.relpath(os.path.join(suite_home(args.suite), f"{method}.json"))
        if not os.path.exists(path):
            raise UserError(f"{path} is missing: python tune.py --method {method} --out {path} first (README shows the study's commands)")
        with open(path) as f:
            summary = json.load(f)
        if not summary.get("best"):
            raise UserError(f"{path} has no finished trial")
        searched = {flag for trial in summary["trials"] for flag in trial.get("params", {})}
        if searched != set(TUNING_SPACES[method]):  # the study searched another space than the method's today
            raise UserError(f"{path} searched {', '.join(sorted(searched))}, not today's space of {method} "
                            f"({', '.join(TUNING_SPACES[method])}): rerun its study, python tune.py --method {method} --out {path}")
        tuned[method] = summary["best"]["params"]
        plan = summary.get("plan", {})
        counted = [t for t in summary["trials"] if t.get("state", "COMPLETE") in FINISHED]  # tune.py's count: a stopped trial is replaced
        budgets[method] = (len(counted), tuple(plan.get("seeds", ())), plan.get("steps"), plan.get("env_id"))
    if len(set(budgets.values())) > 1:  # the same budget for every method, or the comparison is not fair
        raise UserError("the tuning studies differ in trials, seeds, steps or task: "
                        + "; ".join(f"{m}: {b[0]} trials, seeds {list(b[1])}, {b[2]} steps, {b[3]}" for m, b in budgets.items()))
    return tuned


def tuning(ctx) -> list:
    """Each method tuned by tune.py with the same number of trials, its best config beside its defaults, both at the scoring
    seeds and again at the confirmation seeds; tuned against tuned and default against default, each against PRM's."""
    from experiments.sections import robustness
    from experiments.suites import METHODS, TUNING_SPACES, tuned_cell

    scoring = set(ctx.args.seeds)
    rows, comparisons, cells = [], [], {}
    for method in ctx.args.methods:
        default = cell_like(ctx, method=method, task=LUNAR, flags=(), alpha=1.0)
        tuned = None
        if method in TUNING_SPACES:
            with open(os.path.join(suite_home(ctx.args.suite), f"{method}.json")) as f:
                summary = json.load(f)
            key = tuned_cell(method, LUNAR, ctx.args.total_timesteps, summary["best"]["params"]).key
            tuned = next((c for c in ctx.cells if c.key == key and ctx.cell_rows(c)), None)
        if default is None:
            continue
        cells[method] = (default, tuned)
        name = f"tuning:{method}"
        ctx.values.update({name + ":default": fmt_mean_std(ctx.finals(default, seeds=scoring)),
                           name + ":default20": fmt_mean_std(ctx.finals(default)),
                           name + ":default:robust": robustness(ctx, default, ctx.finals(default))})
        if tuned is None:
            rows.append([METHODS[method].label, "–", "–", "defaults only", "–", ctx.values[name + ":default"],
                         ctx.values[name + ":default20"], "–", "–", "–", "–", ctx.values[name + ":default:robust"], "–"])
            continue
        states = [t["state"] for t in summary["trials"]]
        space = ", ".join(f"{flag} {kind} [{low:g}, {high:g}]" for flag, (kind, low, high) in TUNING_SPACES[method].items())
        flags = ", ".join(f"{flag} {value:.3g}" if isinstance(value, float) else f"{flag} {value}"
                          for flag, value in summary["best"]["params"].items())
        stopped = f"; {states.count('STOPPED')} stopped by a session's end, replaced by new trials" if "STOPPED" in states else ""
        words = {"COMPLETE": "complete", "PRUNED": "pruned", "FAIL": "failed"}
        counts = ", ".join(f"{states.count(state)} {words[state]}" for state in FINISHED if state != "FAIL" or state in states)
        ctx.values.update({name + ":trials": f"{sum(states.count(state) for state in FINISHED)} ({counts}{stopped})",
                           name + ":flags": flags, name + ":best": f"{summary['best']['value']:.1f}",
                           name + ":tuned": fmt_mean_std(ctx.finals(tuned, seeds=scoring)),
                           name + ":tuned20": fmt_mean_std(ctx.finals(tuned)),
                           name + ":tuned:sampled": fmt_mean_std(ctx.finals(tuned, "sampled")),
                           name + ":tuned:robust": robustness(ctx, tuned, ctx.finals(tuned)),
                           name + ":vs:default": ctx.compare(tuned, default)})
        ctx.values.setdefault("tuning:seeds", ", ".join(map(str, summary["plan"]["seeds"])))
        ctx.values.setdefault("tuning:confirmation", ", ".join(map(str, ctx.args.confirmation_seeds)) or "none")
        rows.append([METHODS[method].label, space, ctx.values[name + ":trials"], flags, ctx.values[name + ":best"],
                     *(ctx.values[name + k] for k in (":default", ":default20", ":tuned", ":tuned20", ":tuned:sampled", ":vs:default",
                                                       ":default:robust", ":tuned:robust"))])
    teacher = ctx.teachers.get(shipped_teacher(LUNAR))
    if rows and teacher:  # the teacher's own test beside the students, compared with nothing
        ctx.values["tuning:teacher"] = (f"{fmt_teacher_test(teacher, LUNAR.digits)} (± over its own {teacher['episodes']} test "
                                        f"episodes; {fmt_teacher_cost(teacher)} env steps to make)")
        rows.append(["*the teacher, acting alone*", "–", "–", "–", "–", ctx.values["tuning:teacher"]] + ["–"] * 7)
    for kind, index in (("tuned", 1), ("default", 0)):  # each against PRM's of the same kind, at every seed both ran
        prm = cells.get("prm", (None, None))[index]
        for method, pair in cells.items():
            if method != "prm" and prm is not None and pair[index] is not None:
                token = ctx.compare(pair[index], prm)
                ctx.values[f"tuning:{method}:{'' if kind == 'tuned' else 'default:'}vs:prm"] = token
                comparisons.append([f"{METHODS[method].label}, {kind}, against PRM, {kind}", token])
    if "ppo" in cells and "sb3-ppo" in cells:  # our PPO beside SB3's, the same config, the same student-alone protocol
        ctx.values["tuning:ppo:vs:sb3-ppo"] = ctx.compare(cells["ppo"][0], cells["sb3-ppo"][0])
        comparisons.append(["PPO (ours), default, against SB3's PPO, the same config", ctx.values["tuning:ppo:vs:sb3-ppo"]])
    if not rows:
        return []
    return ["## Tuned against default, tuned against tuned", "",
            "`tune.py` ran an Optuna study of each method's flags with the same number of trials and the same seeds "
            f"({ctx.values.get('tuning:seeds', '–')}: none of the seeds that score the configs below), the value of a trial the "
            "student alone's deterministic final return averaged over its seeds; the best trial's config then ran beside the "
            f"method's defaults at the {len(scoring)} scoring seeds and again at {len(ctx.args.confirmation_seeds)} confirmation seeds "
            f"({', '.join(map(str, ctx.args.confirmation_seeds))}), which neither the studies nor the scoring grid used. The comparisons "
            "are over all of a cell's seeds. Optuna's TPE samples its first ten trials at random, so a study of ten trials or "
            "fewer is a random search.", "",
            *table(["method", "search space", "trials", "best trial's flags", "best trial's value, tuning seeds",
                    f"default, {len(scoring)} scoring seeds", "default, all seeds", f"tuned, {len(scoring)} scoring seeds",
                    "tuned, all seeds", "tuned, sampled", "tuned against default", "default: worst seed; swinging late",
                    "tuned: worst seed; swinging late"], rows),
            "", *table(["comparison", "P(first > second), exact p"], comparisons)]
