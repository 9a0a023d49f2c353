"""The report sections every suite can declare: its teachers, the ranking of the student alone per task, the paper's
Tables 1 and 2 on the training episodes, training metrics, sample costs and curves. A section reads the Context and
returns its lines; a comparison it prints is added to the report's family and filled in once the family is complete."""

import numpy as np

from experiments.collect import LATE_EVALUATIONS, teacher_info
from experiments.plots import plot_curves, plot_student_alone
from experiments.stats import iqm_with_ci
from experiments.suites import EVAL_INTERVAL, EVAL_WINDOW, SUITE_TASKS, TEACHER_TARGET, shipped_teacher, task_threshold
from experiments.tables import fmt_mean_std, fmt_rate, fmt_solve, fmt_teacher_cost, fmt_teacher_test, per_seed, table


def first_read_out_note(rows: list) -> str:
    """A student-alone time to solve cannot be read before EVAL_WINDOW evaluations: a run solved there may have solved earlier,
    so its value is an upper bound, said beside it."""
    floors = [r.get("eval_first_read_out", EVAL_WINDOW * EVAL_INTERVAL) for r in rows]  # JSRL's: in the env steps it spent
    floors = [floor for r, floor in zip(rows, floors) if r["eval_solved"] and r["eval_steps_to_solve"] <= floor]
    return f"; {len(floors)} at the first possible read-out ({np.mean(floors) / 1000:.0f}k), an upper bound" if floors else ""


def alone_solve(rows: list) -> str:
    return fmt_solve(rows, "eval_steps_to_solve", "eval_solved", 1000, "k") + first_read_out_note(rows)


def diagnose(ctx, cell, rs: list):
    """The values a discussion quotes of a cell's runs, beside its returns: the regret's size at the first and the last update,
    the teacher's agreement late, the guide's share of the steps and how many seeds' guide horizon reached 0, the episodes'
    length (means over seeds)."""
    key = f"{cell.task.name}:{cell.key}"
    if "regret_start" in rs[0]:
        ctx.values[key + ":regret"] = (f"{np.mean([r['regret_start'] for r in rs]):.2f} a step in the first rollout, "
                                       f"{np.mean([r['regret_end'] for r in rs]):.2f} in the last")
    if "teacher_agreement" in rs[0]:
        ctx.values[key + ":agreement"] = f"{np.nanmean([r['teacher_agreement'] for r in rs]):.0%}"
    if cell.spec.teacher_acts:
        ctx.values[key + ":guided"] = f"{np.mean([r['guided_share'] for r in rs]):.0%}"
        ctx.values[key + ":guide_off"] = f"{sum(r.get('guide_zero_at') not in (None, '') for r in rs)}/{len(rs)}"
        spent = [r["curriculum_env_steps"] / (r["student_env_steps"] + r["curriculum_env_steps"]) for r in rs]  # of its budget
        ctx.values[key + ":curriculum"] = f"{np.mean(spent):.0%}"
    ctx.values[key + ":length"] = f"{np.mean([r['final_100_length'] for r in rs]):.0f}"


def teachers(ctx) -> list:
    """Each task's teacher: its own test, its solved rate and its cost in env steps."""
    tasks = SUITE_TASKS[ctx.args.suite]
    rows = []
    for task in tasks:
        for path in sorted({c.teacher_file for c in ctx.cells if c.task == task and c.teacher_file}):
            t = ctx.teachers[path]
            d = task.digits
            rows.append([task.name, f"{task_threshold(task, ctx.args):g}", f"`{path}`",
                         f"{fmt_teacher_test(t, d)} ({t['episodes']} episodes)",
                         fmt_rate(t["solved_rate"]), fmt_teacher_cost(t), f"`{t['command']}`"])
            ctx.values[f"teacher:{task.name}:{path}"] = fmt_teacher_test(t, d)
    if not rows:
        return []
    target, short = TEACHER_TARGET.get(ctx.args.suite), []
    for task in tasks if target is not None else ():
        t = ctx.teachers.get(shipped_teacher(task))
        if t is not None and t["solved_rate"] is not None and t["solved_rate"] < target:
            short.append(f"{task.name}'s solves {fmt_rate(t['solved_rate'])} after {t['train_steps']:,} training env steps")
    return ["## The tasks and their teachers", "",
            "Each teacher was tested greedily on its own disjoint-seed episodes; its solved rate is against the env's reward_threshold "
            "(– where the env has none); its cost is every env step it took: training, validation and test.", "",
            *table(["task", "solved at", "teacher", "teacher's test return", "solved rate", "teacher's env steps", "made by"], rows),
            *(["", f"Short of the solved rate of {target:.2f} this suite asks of a strong teacher on held-out seeds: "
                   + "; ".join(short) + " (the budget its command gives)."] if short else [])]


def teacher_rows(ctx, cells: list, width: int) -> list:
    """A row for each teacher the cells use, unranked and compared with nothing: its own greedy test (its 100 held-out
    episodes, not the students' evaluation seeds), its solved rate and its env steps."""
    rows, d = [], cells[0].task.digits
    for path in sorted({c.teacher_file for c in cells if c.teacher_file}):
        t = ctx.teachers[path]
        row = ["–", f"the teacher, acting alone (`{path}`)",
               f"{fmt_teacher_test(t, d)} (± over its {t['episodes']} test episodes; solved {fmt_rate(t['solved_rate'])})"]
        rows.append(row + ["–"] * (width - len(row) - 1) + [fmt_teacher_cost(t)])
        if path == shipped_teacher(cells[0].task):  # what README's blocks quote beside the students
            ctx.values[f"{cells[0].task.name}:teacher:test"] = fmt_teacher_test(t, d)
            ctx.values[f"{cells[0].task.name}:teacher:cost"] = fmt_teacher_cost(t)
    return rows


def robustness(ctx, cell, finals: np.ndarray) -> str:
    """The worst seed's final return and how many seeds swing late: their last LATE_EVALUATIONS evaluations' deterministic
    means spread over more than a quarter of the way from a random policy's return to the solved threshold (to the shipped
    teacher's test return on a task whose threshold is any success: Task.swing_to_teacher)."""
    from experiments.baselines import load

    task = cell.task
    top = teacher_info(shipped_teacher(task))["mean"] if task.swing_to_teacher else task_threshold(task, ctx.args)
    bound = 0.25 * (top - load()[task.env_id])
    spreads = [r.get("eval_late_spread", np.nan) for r in ctx.cell_rows(cell)]
    swing = sum(spread > bound for spread in spreads if np.isfinite(spread))
    return f"{np.min(finals):.{task.digits}f}; {swing}/{sum(np.isfinite(spreads))} swing late"


def ranking(ctx) -> list:
    """Per task, the suite's methods ranked on the student alone's deterministic final return, the sampled one beside it,
    each against PPO and against PRM."""
    lines = ["## The student alone, ranked", "",
             f"Final return: the student acting alone, the mean of its last {EVAL_WINDOW} evaluations; deterministic (the ranking) and "
             "sampled. Env steps to solve: the first evaluation at which the deterministic final return reaches the task's threshold "
             "(JSRL's counts the env steps it had spent, its curriculum's evaluations too, as its budget does). "
             "Training return: the last 100 training episodes' raw return (JSRL's partly acted by its guide, †). Env steps in all: "
             "the student's, the teacher's cost and JSRL's evaluations of its combined policy. The teacher's own row is its greedy test "
             "on its own held-out episodes, beside the students, never ranked. A seed swings late when the deterministic means of its "
             f"last {LATE_EVALUATIONS} evaluations span more than a quarter of the way from a random policy's return to the "
             "solved threshold (a late collapse or swing that a mean of the last three can hide)"
             + ("; here, whose threshold is any success, to the shipped teacher's test return."
                if any(t.swing_to_teacher for t in SUITE_TASKS[ctx.args.suite]) else ".")]
    for task in SUITE_TASKS[ctx.args.suite]:
        cells = [c for c in ctx.base(task) if np.isfinite(ctx.finals(c)).all()]  # an SB3 run has no student-alone evaluation
        if not cells:
            continue
        by_method = {c.method: c for c in reversed(cells)}  # each method's first cell: its references and JSRL's learner
        ppo, prm = by_method.get("ppo"), by_method.get("prm")
        rows, d = [], task.digits
        for rank, cell in enumerate(sorted(cells, key=lambda c: -np.nanmean(ctx.finals(c))), 1):
            rs, finals = ctx.cell_rows(cell), ctx.finals(cell)
            iqm, (lo, hi) = iqm_with_ci(finals, ctx.args.bootstrap_resamples)
            rows.append([rank, cell.label, fmt_mean_std(finals, d), fmt_mean_std(ctx.finals(cell, "sampled"), d), alone_solve(rs),
                         f"{iqm:.{d}f} [{lo:.{d}f}, {hi:.{d}f}]",
                         "–" if ppo is None or cell == ppo else ctx.compare(cell, ppo),
                         "–" if prm is None or cell in (prm, ppo) else ctx.compare(cell, prm),
                         per_seed(finals, d), robustness(ctx, cell, finals),
                         fmt_mean_std([r["final_100_return"] for r in rs], d) + (" †" if cell.spec.teacher_acts else ""),
                         f"{np.mean([r['env_steps_with_teacher'] for r in rs]):,.0f}"])
            ctx.values[f"{task.name}:{cell.key}:final"] = fmt_mean_std(finals, d)
            ctx.values[f"{task.name}:{cell.key}:sampled"] = fmt_mean_std(ctx.finals(cell, "sampled"), d)
            ctx.values[f"{task.name}:{cell.key}:solve"] = alone_solve(rs)
            ctx.values[f"{task.name}:{cell.key}:robust"] = robustness(ctx, cell, finals)
            diagnose(ctx, cell, rs)
            for other, name in ((ppo, "ppo"), (prm, "prm")):
                if other is not None and cell not in (other, ppo if name == "prm" else None):
                    ctx.values[f"{task.name}:{cell.key}:vs:{name}"] = ctx.compare(cell, other)
        rows += teacher_rows(ctx, cells, 12)
        threshold = task_threshold(task, ctx.args)
        lines += ["", f"### {task.name}", "", f"{task.why}; solved at {threshold:g}.", "",
                  *table(["rank", "method", "final return, deterministic", "sampled", "env steps to solve", "IQM [95% CI]",
                          "against PPO", "against PRM", "per seed, deterministic", "worst seed; seeds swinging late",
                          "training return (last 100)", "env steps in all"], rows)]
        jsrl, dqn = by_method.get("dqn-jsrl"), by_method.get("dqn")
        if jsrl and dqn:  # JSRL's gain is over its own learner, the same DQN with no guide
            token = ctx.values[f"{task.name}:{jsrl.key}:vs:dqn"] = ctx.compare(jsrl, dqn)
            lines += ["", f"{jsrl.label} against {dqn.label}: {token}."]
    return lines


def paper_tables(ctx) -> list:
    """Tables 1 and 2 beside the paper's claims, on the training episodes (the paper's metrics; JSRL's are partly its guide's)."""
    task = SUITE_TASKS[ctx.args.suite][0]
    w = ctx.args.window
    rows = []
    for cell in ctx.base(task):
        rs = ctx.cell_rows(cell)
        rows.append([cell.label + (" †" if cell.spec.teacher_acts else ""), fmt_solve(rs, "env_steps_to_solve", "solved", 1000, "k"),
                     fmt_solve(rs, "episodes_to_solve", "solved"), cell.spec.paper_solve or "–",
                     fmt_mean_std([r["final_100_return"] for r in rs]), cell.spec.paper_final or "–",
                     fmt_mean_std([r["stability"] for r in rs])])
        ctx.values[f"{task.name}:{cell.key}:training"] = fmt_mean_std([r["final_100_return"] for r in rs])
        ctx.values[f"{task.name}:{cell.key}:steps_to_solve"] = fmt_solve(rs, "env_steps_to_solve", "solved", 1000, "k")
        ctx.values[f"{task.name}:{cell.key}:episodes_to_solve"] = fmt_solve(rs, "episodes_to_solve", "solved")
        ctx.values[f"paper:{cell.method}:solve"], ctx.values[f"paper:{cell.method}:final"] = cell.spec.paper_solve, cell.spec.paper_final
    peer = [c for c in ctx.base(task) if c.method == "sb3-ppo"]
    ppo = next((c for c in ctx.base(task) if c.method == "ppo"), None)
    if peer and ppo:  # SB3 runs have no student-alone evaluation: the peer is compared on the training return
        train = [np.array([r["final_100_return"] for r in ctx.cell_rows(c)]) for c in (peer[0], ppo)]
        token = ctx.family.add(train[0], train[1], "SB3 PPO against ours, training return")
        ctx.values["peer:sb3:vs:ppo"] = token
        rows.append(["SB3 PPO against ours, on the training return (last 100)", token, "", "", "", "", ""])
    return ["## Tables 1 and 2: the training episodes, beside the paper's claims", "",
            "The paper's metrics, on the raw return of the training episodes. Episodes to solve: the first episode at which the "
            f"{w}-episode moving average reaches {task_threshold(task, ctx.args):g}; env steps to solve: the student's env step at that "
            "episode (unlike "
            "episodes, it does not depend on how long episodes are: a per-step penalty makes them shorter). A run that never gets "
            f"there is censored at its end. Final: the mean raw return of the last {w} training episodes. Stability: the std of the "
            f"{w}-episode moving average over the second half of the run's episodes. † the guide acts in some of these episodes, "
            "so they are no score: rank it by the student alone.", "",
            *table(["method", "env steps to solve", "episodes to solve", "paper", f"final return, training (last {w})", "paper",
                    "stability"], rows)]


def training(ctx) -> list:
    """Per task, the paper's metrics on the training episodes, the episodes' length and speed."""
    w = ctx.args.window
    lines = ["## Training episodes: the paper's metrics", "",
             f"On the raw return of the training episodes: {w}-episode moving average reaching the task's threshold (censored at the "
             f"run's end), the last {w} episodes' return and length, and the stability of the moving average; SPS: env steps a second "
             "of every seed in a process, over its wall time."]
    for task in SUITE_TASKS[ctx.args.suite]:
        rows = []
        for cell in ctx.base(task):
            rs = ctx.cell_rows(cell)
            rows.append([cell.label + (" †" if cell.spec.teacher_acts else ""), fmt_solve(rs, "env_steps_to_solve", "solved", 1000, "k"),
                         fmt_solve(rs, "episodes_to_solve", "solved"), fmt_mean_std([r["final_100_return"] for r in rs]),
                         fmt_mean_std([r["final_100_length"] for r in rs], 0), fmt_mean_std([r["stability"] for r in rs]),
                         f"{np.mean([r['sps'] for r in rs if r['sps']]):.0f}"])
            ctx.values[f"{task.name}:{cell.key}:length"] = fmt_mean_std([r["final_100_length"] for r in rs], 0)
        if rows:
            lines += ["", f"### {task.name}", "", *table(["method", "env steps to solve", "episodes to solve", f"final return (last {w})",
                                                            f"episode length (last {w})", "stability", "SPS (mean)"], rows)]
    return lines


def costs(ctx) -> list:
    rows = []
    for task in SUITE_TASKS[ctx.args.suite]:
        for cell in ctx.base(task):
            rs = ctx.cell_rows(cell)
            rows.append([task.name, cell.label, f"{np.mean([r['student_env_steps'] for r in rs]):,.0f}", f"{rs[0]['teacher_env_steps']:,}",
                         f"{np.mean([r['curriculum_env_steps'] for r in rs]):,.0f}",
                         f"{np.mean([r['env_steps_with_teacher'] for r in rs]):,.0f}",
                         f"{np.mean([r['guided_share'] for r in rs]):.1%}", f"{np.mean([r['eval_env_steps'] for r in rs]):,.0f}"])
    return ["## Sample cost", "",
            "Env steps a run: the student's own (its training), the teacher's cost (every env step its file records), "
            "JSRL's evaluations of its combined policy (its curriculum's, paid out of its budget, so its own steps are fewer), all of "
            "them, the share of the student's steps its guide "
            "acted, and the student-alone evaluations (a measurement, counted for no method).", "",
            *table(["task", "method", "student", "teacher", "curriculum evaluations", "in all", "acted by the guide", "evaluation"], rows)]


def curves(ctx) -> list:
    tasks = [task for task in SUITE_TASKS[ctx.args.suite] if ctx.base(task)]
    if not tasks:
        return []
    plot_student_alone(ctx, tasks, "student_alone.png")
    plot_curves(ctx, tasks, "training_curves.png")
    return ["## Curves", "", "![the student alone, deterministic, by env steps](student_alone.png)", "",
            "![training episodes' raw return, moving average, by env steps](training_curves.png)"]


def normalised(ctx, cell, random: dict) -> np.ndarray:
    """A cell's deterministic final returns as (score - random) / (teacher - random) on its task: 0 the random policy's, 1 its
    task's teacher's test return."""
    teacher = ctx.teachers[next(c.teacher_file for c in ctx.cells if c.task == cell.task and c.teacher_file)]["mean"]
    return (ctx.finals(cell) - random[cell.task.env_id]) / (teacher - random[cell.task.env_id])


def aggregate(ctx) -> list:
    """Across the suite's tasks: each method's IQM of normalised scores with a stratified bootstrap CI, and its performance
    profile (rliable's definitions, computed here; rliable itself is only a cross-check in the tests)."""
    from experiments.baselines import load
    from experiments.stats import aggregate_iqm, performance_profile
    from experiments.plots import finish, pyplot

    random = load()
    tasks = [task for task in SUITE_TASKS[ctx.args.suite] if ctx.base(task)]
    methods = [m for m in ctx.args.methods if all(any(c.method == m for c in ctx.base(task)) for task in tasks)]
    if len(tasks) < 2 or not methods or not all(any(c.task == t and c.teacher_file for c in ctx.cells) for t in tasks):
        return []  # a score is normalised by the task's teacher: with no teacher-using cell the report has none
    taus = np.linspace(-0.5, 1.5, 81)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.6))
    rows = []
    for m in methods:
        cells = [next(c for c in ctx.base(task) if c.method == m) for task in tasks]
        scores = [normalised(ctx, cell, random) for cell in cells]
        iqm, (low, high) = aggregate_iqm(scores, ctx.args.bootstrap_resamples)
        ctx.values[f"aggregate:{m}"] = f"{iqm:.2f} [{low:.2f}, {high:.2f}]"
        rows.append([cells[0].label, f"{iqm:.2f} [{low:.2f}, {high:.2f}]", ", ".join(f"{np.median(s):.2f}" for s in scores)])
        profile, plo, phi = performance_profile(scores, taus, ctx.args.bootstrap_resamples)
        line, = ax.plot(taus, profile, label=cells[0].label)
        ax.fill_between(taus, plo, phi, color=line.get_color(), alpha=0.15)
    ax.set_xlabel("normalised score tau: (return - random) / (teacher - random)")
    ax.set_ylabel("share of runs with a score above tau")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    finish(fig, ctx, "profile.png")
    return ["## Across the tasks", "",
            "Each run's deterministic final return, normalised per task as (return - random) / (teacher - random): 0 is the random "
            "policy's return (`results/random_baselines.json`: "
            + ", ".join(f"{t.env_id} {random[t.env_id]:.{t.digits + 1}f}" for t in tasks)  # a decimal finer than the returns
            + "), 1 the task's teacher's test return. The IQM pools every run of every task; its 95% CI is a stratified percentile "
            f"bootstrap (runs resampled within each task; {ctx.seeds} a task, so the interval is too narrow). rliable's definitions.", "",
            *table(["method", "IQM of normalised scores [95% CI]", "median per task (" + ", ".join(t.name for t in tasks) + ")"], rows),
            "", "![performance profile](profile.png)"]
