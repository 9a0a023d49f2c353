"""A suite's report, built from the sections the suite declares: report.md, runs.csv, its figures, the archive of the runs'
data, and the suite's block of README (generated, between its markers)."""

import datetime
import glob
import json
import os
import re
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from common.cli import UserError
from common.metrics import SUMMARY_FILE
from common.outputs import write_file, write_json
from experiments import store
from experiments.collect import run_metrics, teacher_info, write_runs_csv
from experiments.launch import is_finished
from experiments.stats import Family, smallest_p
from experiments.suites import (FIELD_STEPS, METHODS, ROOT, SPEED_ENVS, SUITE_HOURS, SUITE_LEFT_OUT, SUITE_TASKS, base_cells,
                               cell_seeds, plan_cells, suite_home, task_threshold)
from experiments.tables import fmt_stats, fmt_comparison, fmt_p


@dataclass
class Context:
    """What every section reads: the suite's cells and runs, the finished runs' rows, where their files are, and the
    report's family of comparisons (filled in by the sections, adjusted once they are all written)."""

    args: object
    cells: list
    runs: list
    rows: list
    runs_dir: str
    family: Family
    made: dict
    grid_seconds: float | None
    teachers: dict = field(default_factory=dict)
    values: dict = field(default_factory=dict)  # what the discussion's placeholders name
    replace: bool = False  # whether its files may replace those in --out-dir (write_report's may_replace)
    finishers: list = field(default_factory=list)  # called once the family is adjusted: values that read adjusted p's

    def cell_rows(self, cell) -> list:
        return sorted((r for r in self.rows if r["task"] == cell.task.name and r["cell"] == cell.key), key=lambda r: r["seed"])

    def finals(self, cell, mode: str = "deterministic", seeds=None) -> np.ndarray:
        """A cell's final returns, seed by seed in increasing order; seeds: only those (default every seed it ran)."""
        key = "eval_final_return" + ("" if mode == "deterministic" else "_sampled")
        return np.array([r[key] for r in self.cell_rows(cell) if seeds is None or r["seed"] in seeds])

    def base(self, task) -> list:
        """The suite's base cells of a task (its methods at the suite's alpha, steps and teacher) that have runs."""
        return [c for c in base_cells(self.args) if c.task == task and self.cell_rows(c)]

    def compare(self, x_cell, y_cell, mode: str = "deterministic") -> str:
        """A token for the comparison of two cells' final returns (filled in once the family is adjusted)."""
        what = f"{x_cell.task.name}: {x_cell.label} vs {y_cell.label}"
        return self.family.add(self.finals(x_cell, mode), self.finals(y_cell, mode), what)

    @property
    def seeds(self) -> int:
        return len(self.args.seeds)


def eval_episodes(runs: list) -> int:
    command = runs[0].command
    return int(command[command.index("--eval-episodes") + 1]) if "--eval-episodes" in command else 0


def most_seeds(cells: list, seeds) -> int:
    """The most seeds a cell runs on (the tuning suite's: its scoring and its confirmation seeds), which its comparisons use."""
    return max((len(cell_seeds(cell, seeds)) for cell in cells), default=len(seeds))


def pack_key(row: dict) -> tuple:
    """Which process made a runs.csv row: a pack's runs share their cell, pack size and wall seconds; a run alone is its seed's."""
    alone = int(row["seeds_in_process"]) == 1
    return (row["task"], row["cell"], row["seeds_in_process"], row["seconds"], *([row["seed"]] if alone else []))


def pack_cpu_seconds(rows: list) -> dict:
    """{process: its CPU seconds} of the rows that record them (runs made before summaries recorded their CPU have none); a
    pack's runs share one process, each row carrying the whole process's."""
    return {pack_key(r): float(r["cpu_seconds"]) for r in rows if np.isfinite(float(r.get("cpu_seconds", np.nan)))}


def budget_line(ctx: Context) -> list:
    """Why a suite's students run fewer steps than its field's: the grid's cost at both budgets, from the PPO cost per env step
    that results/speed_envs.json measured (one seed a process, no evaluation: the runs' own cost, above, is what they took)."""
    if ctx.args.suite in SUITE_HOURS:
        return own_budget_line(ctx, SUITE_HOURS[ctx.args.suite])
    if ctx.args.suite not in FIELD_STEPS or not os.path.exists(os.path.join(ROOT, SPEED_ENVS)):
        return []
    field_steps, hours = FIELD_STEPS[ctx.args.suite]
    with open(os.path.join(ROOT, SPEED_ENVS)) as f:
        measured = json.load(f)["headline"]
    per_step = {t.env_id: measured[t.env_id]["ppo_cpu_per_1k"] / 1000 for t in SUITE_TASKS[ctx.args.suite]}
    steps, grid_hours_a_step = ctx.runs[0].cell.steps, sum(per_step[run.cell.task.env_id] for run in ctx.runs) / 3600

    def cpu_hours(budget: int) -> float:
        return grid_hours_a_step * budget

    costs = ", ".join(f"{k} {v * 1e6:.0f} CPU-us" for k, v in per_step.items())
    return [f"- budget: {steps:,} env steps a student run, not the field's {field_steps:,}: at the PPO cost per env step "
            f"`{SPEED_ENVS[:-5]}.md` measured ({costs}; one seed a process, no evaluation), this grid's {len(ctx.runs)} runs would "
            f"take {cpu_hours(field_steps):.1f} CPU-hours at {field_steps:,} ({cpu_hours(field_steps) / 2:.1f} h of 2-core wall time), "
            f"{cpu_hours(steps):.1f} at {steps:,} ({cpu_hours(steps) / 2:.1f} h), and the suite is to fit in about {hours} h"]


def own_budget_line(ctx: Context, hours: float) -> list:
    """A suite at the default budget: what its whole grid costs at it, from the CPU seconds an env step its own finished runs
    took (evaluations included; a pack's CPU shared by its seeds), beside the hours the suite is to fit in."""
    cpu, steps = pack_cpu_seconds(ctx.rows), {}
    for r in ctx.rows:
        if (key := pack_key(r)) in cpu:
            steps[key] = steps.get(key, 0) + int(float(r["student_env_steps"]))
    if not cpu:
        return []
    per_step, budget = sum(cpu.values()) / sum(steps.values()), ctx.runs[0].cell.steps
    grid_hours = per_step * budget * len(ctx.runs) / 3600
    return [f"- budget: {budget:,} env steps a student run: at the {per_step * 1e6:.0f} CPU-us an env step its runs that record their "
            f"CPU took ({len(cpu)} processes; evaluations included), this grid's {len(ctx.runs)} runs take {grid_hours:.1f} CPU-hours "
            f"({grid_hours / 2:.1f} h of 2-core wall time), and the suite is to fit in about {hours} h"]


def header(ctx: Context, title: str) -> list:
    """A report's opening: what made it, when, from what, the grid, how long, on what, what its statistics are; then every run
    that is missing."""
    seeds = list(dict.fromkeys(seed for cell in ctx.cells for seed in cell_seeds(cell, ctx.args.seeds)))  # confirmation seeds too
    n = most_seeds(ctx.cells, ctx.args.seeds)
    versions = sorted({r["code_version"] for r in ctx.rows})
    cpus = sorted({r["cpu"] for r in ctx.rows})
    packs = {pack_key(r): r["seconds"] for r in ctx.rows}  # a pack's wall and CPU seconds once: its runs share one process
    pack_cpu = pack_cpu_seconds(ctx.rows)
    runs_recorded = sum(pack_key(r) in pack_cpu for r in ctx.rows)  # a pack's rows record its CPU together, or none does
    lines = [f"# {title}", "", f"- command: `{ctx.made['command']}`",
             f"- date: {datetime.date.today().isoformat()}, code version of this report: `{ctx.made['code_version']}`",
             f"- grid: {len(ctx.cells)} cells x {n} seeds ({', '.join(map(str, seeds))})"
             + ("" if len(ctx.runs) == len(ctx.cells) * n else ", or the fewer a cell names (its table gives them)")
             + f": {len(ctx.runs)} runs, {len(ctx.rows)} finished",
             "- wall time: " + (f"{ctx.grid_seconds / 60:.1f} min for the runs this command made, {ctx.args.workers} processes at a time"
                                if ctx.grid_seconds is not None else "not measured by this command (report written from finished runs)")
             + f"; the runs' processes took {sum(packs.values()) / 60:.1f} process-minutes in all (wall time, a stopped or shared "
             "process's included)"
             + (f", and {sum(pack_cpu.values()) / 60:.1f} CPU-minutes (user + system)"
                + ("" if runs_recorded == len(ctx.rows) else f" over the {runs_recorded} runs that record it")
                if pack_cpu else ""),
             "- every return is the raw environment return, whatever reward the learner saw; shaped, scaled, normalised or delayed "
             "rewards are never scores",
             "- ± is the sample standard deviation over seeds (ddof=1); times to solve with censored runs are bounds, given as k/n "
             "solved with no ±",
             f"- the student alone: {eval_episodes(ctx.runs)} episodes a mode every evaluation, deterministic (greedy, or the "
             "Gaussian's mean) and sampled" + (" (a DQN student: epsilon-greedy at its final epsilon)" if any(
                 METHODS[c.method].command[0] == "dqn_jsrl.py" for c in ctx.cells) else "")
             + " on the same start states, new start states each evaluation; the final return is the mean "
             "of the last 3 evaluations (3 x that many distinct start states); runs are ranked on the deterministic one",
             f"- comparisons: P(X > Y) with a 95% percentile bootstrap over the {n} seeds a side, or a cell's fewer (too narrow at this "
             "n), the exact "
             f"two-sided Mann-Whitney p and its Holm adjustment over this report's family, the {len(ctx.family)} distinct comparisons "
             "printed in it (one printed twice, or of the same runs' values under other names, counted once); the smallest "
             f"p {n} runs against {n} can give is {fmt_p(smallest_p(n, n))}; a pair whose adjusted p is 0.05 or "
             "more is 'not distinguishable'; per-seed values are listed in increasing seed order",
             "- the runs were made by code version(s) " + ", ".join(f"`{v}`" for v in versions) + " on CPU(s) " + ", ".join(cpus)
             + " (runs are bitwise reproducible on one CPU model, not across models: float kernels differ)", *budget_line(ctx),
             *[f"- left out: {METHODS[m].label} ({why})" for m, why in SUITE_LEFT_OUT.get(ctx.args.suite, {}).items()]]
    finished = {(r["task"], r["cell"], r["seed"]) for r in ctx.rows}
    missing = [run for run in ctx.runs if (run.cell.task.name, run.cell.key, run.seed) not in finished]
    if missing:
        lines.append(f"- **unfinished**: {len(missing)} of the grid's {len(ctx.runs)} runs are not here; every table below is of the "
                     "finished ones, and this report's command without --report-only restores them (from its archive, on a fresh "
                     "clone too) and makes the rest")
    planned, cells = Counter((run.cell.task.name, run.cell.key) for run in ctx.runs), {}
    for run in missing:
        cells.setdefault((run.cell.task.name, run.cell.key), []).append(run)
    for (task, key), runs in cells.items():  # one line a cell: none of its runs finished, some, or one missing (by its name)
        if len(runs) == 1:
            lines.append(f"- **missing run** {runs[0].name}")
        elif len(runs) == planned[(task, key)]:
            lines.append(f"- **not yet run** {task} {key}, all {len(runs)} seeds")
        else:
            lines.append(f"- **missing runs** {task} {key}, {len(runs)} of its {planned[(task, key)]} seeds: "
                         + ", ".join(str(seed) for seed in sorted(run.seed for run in runs)))
    return lines


def fill(lines: list, ctx: Context) -> list:
    """The comparison tokens replaced by their Holm-adjusted text, in the lines and in the values; beside a value that is one
    comparison, its phrase (key:word: "ends above", "ends below" or "is not distinguishable from")."""
    ctx.family.adjust()
    for finisher in ctx.finishers:
        finisher()

    def replace(match):
        return fmt_comparison(ctx.family.items[int(match.group(1))])

    for key, value in list(ctx.values.items()):
        if isinstance(value, str) and re.fullmatch(r"⟦(\d+)⟧", value):
            item = ctx.family.items[int(value[1:-1])]
            ctx.values[key + ":word"] = ("is not distinguishable from" if item["p_holm"] >= 0.05
                                         else "ends above" if item["poi"] > 0.5 else "ends below")
            ctx.values[key + ":stats"] = fmt_stats(item)  # its numbers, beside the word
        if isinstance(value, str):
            ctx.values[key] = re.sub(r"⟦(\d+)⟧", replace, value)
    return [re.sub(r"⟦(\d+)⟧", replace, line) for line in lines]


def render_discussion(path: str, ctx: Context) -> list:
    """The suite's discussion, hand-written with no number of its own: each {{name}} is a value a section computed."""
    if not os.path.exists(path):
        return []
    text = open(path).read()
    missing = sorted(set(re.findall(r"\{\{([\w.:+-]+)\}\}", text)) - set(ctx.values))
    if missing:
        raise UserError(f"{path} names values no section computed: {', '.join(missing)}")
    return re.sub(r"\{\{([\w.:+-]+)\}\}", lambda m: str(ctx.values[m.group(1)]), text).rstrip("\n").split("\n")


def collect_rows(runs: list, runs_dir: str, args, teacher_costs: dict) -> list:
    return [run_metrics(run, runs_dir, args, teacher_costs.get(run.cell.teacher_file, 0)) for run in runs if is_finished(run, runs_dir)]


def source_folder(runs: list, args, archive: str) -> str:
    """Where the runs' files are read: the runs folder; where it lacks finished runs the committed archive holds, a folder of
    the archive's runs with the runs folder's finished ones over them."""
    missing = [run for run in runs if not is_finished(run, args.runs_dir)]
    if not missing or not os.path.exists(archive):
        return args.runs_dir
    held = store.archive_names(archive)
    if not any(run.name in held for run in missing):
        return args.runs_dir
    print(f"{sum(run.name in held for run in missing)} of the runs are not in {args.runs_dir}: reading them from "
          f"{os.path.relpath(archive, ROOT)}")
    folder = store.extract_archive(archive)
    for run in runs:
        if is_finished(run, args.runs_dir):
            target = os.path.join(folder, run.name)
            if os.path.isdir(target):
                import shutil

                shutil.rmtree(target)
            os.symlink(os.path.abspath(run.folder(args.runs_dir)), target)
    return folder


# The flags that choose a report's runs and its statistics (not where or how fast the runs are made): its grid.
GRID_FLAGS = ("suite", "methods", "seeds", "total_timesteps", "alpha", "teacher", "window", "threshold", "matched_budget_steps",
              "bootstrap_resamples")


def grid_of(args) -> dict:
    names = GRID_FLAGS + (("confirmation_seeds",) if getattr(args, "confirmation_seeds", ()) else ())  # the tuning suite's second set
    return {name: list(value) if isinstance(value := getattr(args, name, None), tuple) else value for name in names}


REPORT_FILES = ("report.md", "runs.csv", "values.json", store.ARCHIVE)  # and its figures, *.png


def recorded_values(out_dir: str) -> dict:
    """The values.json of the report in out_dir ({} if it has none)."""
    path = os.path.join(out_dir, "values.json")
    if not os.path.exists(path):
        return {}
    with open(path) as f:
        return json.load(f)


def archived(out_dir: str) -> set:
    """The runs the archive in out_dir holds (none if it has none)."""
    archive = os.path.join(out_dir, store.ARCHIVE)
    return store.archive_names(archive) if os.path.exists(archive) else set()


def unfinished(out_dir: str) -> str | None:
    """'N of M runs' where the report in out_dir is of a grid still running (written before all its runs had finished), else None."""
    values = recorded_values(out_dir)
    done, planned = values.get("runs_finished", 0), values.get("runs_planned", 0)
    return f"{done} of {planned} runs" if done < planned else None


def may_replace(args, runs_missing: int | None = None, finished: list | None = None) -> bool:
    """Whether this report may write over the files in --out-dir (common.outputs): where none is there, with --overwrite, in the
    scratch folder of a grid that is not its suite's own, as the same grid's report from all its runs, or, while that grid is
    unfinished, from every run its archive there holds (finished: the names of this report's runs). Otherwise a UserError
    saying why; runs_missing None (before the grid has run) checks the grid alone."""
    held = [name for name in REPORT_FILES if os.path.exists(os.path.join(args.out_dir, name))]
    if args.overwrite or getattr(args, "scratch_out", False) or not (held or glob.glob(os.path.join(args.out_dir, "*.png"))):
        return True
    recorded = recorded_values(args.out_dir).get("grid")
    if recorded != grid_of(args):
        differ = ", ".join(f"{k} {recorded.get(k)!r}" for k, v in grid_of(args).items() if recorded.get(k) != v) if recorded else "no grid"
        raise UserError(f"{args.out_dir} holds the report of another grid ({differ}): not replaced (give --overwrite, or another "
                        "--out-dir; nothing was written)")
    if runs_missing and finished is not None and unfinished(args.out_dir) and archived(args.out_dir) <= set(finished):
        return True  # an unfinished grid's report, replaced by one that reads every run it read and more
    if runs_missing:
        raise UserError(f"{runs_missing} of this grid's runs are missing: the report in {args.out_dir} is not replaced by a report of "
                        "fewer runs (give --overwrite to write it anyway; nothing was written)")
    return True


def write_report(args, grid_seconds: float | None, made: dict, sections: list, title: str) -> list:
    """Every section in order, the family adjusted, report.md and runs.csv written, the archive of its finished runs beside
    them. It replaces a report in --out-dir only as may_replace allows: the same grid's, from all its runs (or, while the grid is
    unfinished, from more of them); the archive holds every finished run, so a later session's grid restores them."""
    cells = plan_cells(args)
    runs = [cell.run(seed) for cell in cells for seed in cell_seeds(cell, args.seeds)]
    archive = os.path.join(args.out_dir, store.ARCHIVE)
    # runs missing from the runs folder are read from this report's archive, or else from its suite's committed one
    folder = source_folder(runs, args, archive if os.path.exists(archive) else os.path.join(suite_home(args.suite), store.ARCHIVE))
    teachers = {c.teacher_file: teacher_info(c.teacher_file) for c in cells if c.teacher_file}
    rows = collect_rows(runs, folder, args, {path: t["cost"] for path, t in teachers.items()})
    finished = [run.name for run in runs if is_finished(run, folder)]
    replace = may_replace(args, len(runs) - len(rows), finished)
    ctx = Context(args, cells, runs, rows, folder, Family(args.bootstrap_resamples), made, grid_seconds, teachers, replace=replace)
    ctx.values.update(grid=grid_of(args), runs_planned=len(runs), runs_finished=len(rows), seeds=len(args.seeds),
                      steps=f"{args.total_timesteps // 1000}k",
                      smallest_p=fmt_p(smallest_p(*[most_seeds(cells, args.seeds)] * 2)), alpha=f"{args.alpha:g}",
                      window=args.window)
    body = []
    for section in sections:
        body += [""] + section(ctx)
    lines = fill(header(ctx, title) + body, ctx)
    discussion = render_discussion(os.path.join(args.out_dir, "discussion.md"), ctx)
    if discussion:
        lines += ["", "## Discussion", ""] + discussion
    write_file(os.path.join(args.out_dir, "report.md"), "\n".join(lines) + "\n", replace)
    write_runs_csv(rows, os.path.join(args.out_dir, "runs.csv"), replace)
    held = archived(args.out_dir)
    if finished and held <= set(finished):  # every finished run's data, from wherever it was read; never an archive of fewer
        store.write_archive(archive, folder, finished, replace)
    elif held - set(finished):
        print(f"{archive} is kept as it is: it holds {len(held - set(finished))} runs this report lacks")
    write_json(os.path.join(args.out_dir, "values.json"), ctx.values, replace, indent=1, sort_keys=True)
    print(f"report written to {os.path.join(args.out_dir, 'report.md')}")
    return rows


def run_seconds(run, runs_dir: str) -> float:
    with open(os.path.join(run.folder(runs_dir), SUMMARY_FILE)) as f:
        return json.load(f).get("seconds", float("nan"))


def thresholds(args) -> dict:
    return {task.name: task_threshold(task, args) for task in SUITE_TASKS[args.suite]}
