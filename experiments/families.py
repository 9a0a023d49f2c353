"""Across the suites: each method's interquartile mean of normalised scores per family of tasks (dense, sparse, MuJoCo) and
over every task, from the committed runs.csv files. A run's score is (its deterministic final return - the random policy's)
/ (the task's shipped teacher's test return - the random policy's): 0 a random policy, 1 the teacher.

    python -m experiments.families    # -> results/families.md, and results/families.json that README's values read
"""

import csv
import json
import os
import sys
from dataclasses import dataclass

import numpy as np

from common.cli import check_flags, parse_args, run_command
from common.outputs import claim, command_line, regenerates, write_file, write_json
from experiments.baselines import load as random_returns
from experiments.report import unfinished as report_unfinished
from experiments.stats import aggregate_iqm
from experiments.suites import METHODS, ROOT, SUITE_OUT, SUITE_STEPS, SUITE_TASKS, Cell, method_label, shipped_teacher
from experiments.tables import table

TASKS = {task.name: task for tasks in SUITE_TASKS.values() for task in tasks}  # every suite's tasks by name
# each family's tasks, and the suite whose runs score them (a task two suites share is scored from the first)
FAMILIES = {"dense": ("paper", "continuous"), "sparse": ("sparse", "minigrid"), "mujoco": ("mujoco",)}

HEADER = ["method", "IQM of normalised scores [95% CI]", "runs", "median per task"]


@dataclass
class Args:
    out: str = "results/families.md"
    """the report (Markdown); its values go beside it as JSON, with the command that made them"""
    bootstrap_resamples: int = 10_000
    """resamples of the stratified bootstrap's interval"""
    overwrite: bool = False
    """replace an existing --out that another command made"""


def family_tasks(family: str) -> list:
    """(suite, task) of each of the family's tasks, once each."""
    seen, tasks = set(), []
    for suite in FAMILIES[family]:
        for task in SUITE_TASKS[suite]:
            if task.name not in seen:
                seen.add(task.name)
                tasks.append((suite, task))
    return tasks


def unfinished(suite: str) -> str | None:
    return report_unfinished(os.path.join(ROOT, SUITE_OUT[suite]))


def read_runs(suite: str) -> list:
    """The suite's committed runs; none while its grid is unfinished, whose cells finished so far would decide which methods
    count on a task and on what seeds."""
    path = os.path.join(ROOT, SUITE_OUT[suite], "runs.csv")
    if not os.path.exists(path) or unfinished(suite):
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def task_scores(suite: str, task, random: dict, runs: list | None = None) -> dict:
    """{method: the normalised scores of its ranked cell's runs} on one task of one suite (empty: not run yet); runs: the
    suite's runs.csv rows, if already read."""
    rows, scores = [r for r in (read_runs(suite) if runs is None else runs) if r["task"] == task.name], {}
    if not rows:
        return scores
    with open(os.path.join(ROOT, shipped_teacher(task)[:-3] + ".json")) as f:
        teacher = json.load(f)["evaluation"]["mean_return"]
    for method in METHODS:
        key = Cell(method, task, SUITE_STEPS.get(suite, 200_000)).key
        finals = [float(r["eval_final_return"]) for r in rows if r["cell"] == key]
        if finals:
            scores[method] = (np.asarray(finals) - random[task.env_id]) / (teacher - random[task.env_id])
    return scores


def aggregate_rows(by_task: dict, resamples: int, values: dict, prefix: str) -> list:
    """A row for each method run on every task of by_task ({task: {method: scores}}): its IQM and interval, its runs."""
    tasks = [t for t, s in by_task.items() if s]
    methods = [m for m in METHODS if tasks and all(m in by_task[t] for t in tasks)]
    rows = []
    for method in methods:
        scores = [by_task[t][method] for t in tasks]
        iqm, (low, high) = aggregate_iqm(scores, resamples)
        values[f"{prefix}:{method}"] = f"{iqm:.2f} [{low:.2f}, {high:.2f}]"
        labels = {method_label(method, TASKS[t]) for t in tasks}  # a continuous family's own names (Q(s, mu(s))); a mixed one's
        label = labels.pop() if len(labels) == 1 else METHODS[method].label
        rows.append((iqm, [label, values[f"{prefix}:{method}"], sum(len(s) for s in scores),
                           ", ".join(f"{np.median(s):.2f}" for s in scores)]))
    return [row for _, row in sorted(rows, key=lambda r: -r[0])]  # the highest IQM first


def summary_line(rows: list) -> str:
    """README's line of a table's rows: each method and its IQM, best first."""
    return "; ".join(f"{label} {iqm}" for label, iqm, *_ in rows) or "no runs yet"


def main(args: Args) -> dict:
    random, values, lines, everything = random_returns(), {}, [], {}
    runs = {suite: read_runs(suite) for suites in FAMILIES.values() for suite in suites}  # each runs.csv read once
    lines += [f"Command: `{args.command}`", "",
              "Each run's score: (its deterministic final return - the random policy's) / (the task's shipped teacher's test return - "
              "the random policy's), so 0 is a random policy and 1 the teacher; the interquartile mean of all runs of all the "
              "family's tasks, with a 95% stratified percentile-bootstrap interval (rliable's aggregate IQM), for each method run "
              "on every task of the family that has runs. A task's runs are its suite's ranked cells (alpha 1, the shipped teacher).", ""]
    for family in FAMILIES:
        by_task = {task.name: task_scores(suite, task, random, runs[suite]) for suite, task in family_tasks(family)}
        everything.update(by_task)
        missing = [name for name, scores in by_task.items() if not scores]
        values[f"{family}:tasks"] = f"{len(by_task) - len(missing)} of its {len(by_task)} tasks run"
        notes = {task.name: f" (its grid unfinished, {unfinished(suite)})" if unfinished(suite) else " (not yet run)"
                 for suite, task in family_tasks(family) if task.name in missing}
        lines += [f"## {family}", "", "Tasks: " + ", ".join(n + notes.get(n, "") for n in by_task) + ".", ""]
        rows = aggregate_rows(by_task, args.bootstrap_resamples, values, family)
        values[f"{family}:line"] = summary_line(rows)
        lines += table(HEADER, rows) + [""] if rows else ["No runs yet.", ""]
    rows = aggregate_rows(everything, args.bootstrap_resamples, values, "all")
    values["all:line"] = summary_line(rows)
    lines += ["## Every task", "", "The methods run on every task that has runs.", "", *table(HEADER, rows)]
    write_file(args.out, "# StepScorer: every method across the task families\n\n" + "\n".join(lines) + "\n", args.replace)
    write_json(args.json, dict(command=args.command, values=values), args.replace, indent=1)
    print(f"{args.out}: {len(values)} aggregates")
    return values


def check_args(args: Args):
    check_flags(args, positive=("bootstrap_resamples",))
    args.out = args.out if os.path.isabs(args.out) else os.path.join(ROOT, args.out)
    args.json = os.path.splitext(args.out)[0] + ".json"
    args.command = command_line("python -m experiments.families", sys.argv[1:])
    args.replace = args.overwrite or regenerates(args.json, args.command)
    claim([args.out, args.json], args.replace)


if __name__ == "__main__":
    run_command(main, parse_args(Args), check_args)
