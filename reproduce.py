"""Reproduce the StepScorer paper and test its claims: each study a suite of cells x seeds, its report under results/.

Runs every unfinished run of the suite (several seeds a process, --workers processes at a time, one torch thread each),
then writes the suite's report from the runs' files: report.md (built from the sections the suite declares), runs.csv,
figures, values.json (every value the discussion and README quote) and runs.tar.xz (the data behind every number). A
finished run is found again and not rerun, so a stopped reproduction resumes; a failed run is reported and the others go
on. Every suite shares one runs folder, so a cell two suites share runs once.

    python reproduce.py                          # the paper's Tables 1 and 2, the peers: 10 methods x 10 seeds -> results/paper
    python reproduce.py --suite sparse           # MountainCar, Acrobot, delayed LunarLander -> results/sparse
    python reproduce.py --suite teacher          # teacher strength, cost, matched budget and alpha -> results/teacher_study
    python reproduce.py --suite continuous       # continuous actions with TD3 critic teachers, the regret's options -> results/continuous
    python reproduce.py --suite controls         # PRM taken apart: reward scale, shaping, the teacher's error -> results/controls
    python reproduce.py --suite tuning           # tune.py's best config of each method beside its defaults -> results/tuning
    python reproduce.py --methods ppo sb3-ppo --out-dir results/baseline_vs_sb3   # our PPO against SB3's (needs .[bench])
    python reproduce.py --suite sparse --report-only   # rewrite a report from finished runs, or from its committed archive
"""

import common  # noqa: F401  first: a Ctrl-C during the slow imports below ends in one line (see common/__init__.py)
import copy
import importlib.util
import os
from dataclasses import dataclass
from typing import Literal

from common.checkpoint import provenance
from common import cli
from common.cli import RunError, UserError, check_flags, parse_args, run_command
from common.outputs import writable_dir
from common.env import make_env
from experiments import continuous, readme, sections, store, studies
from experiments.launch import GridLock, raise_if_drained, run_grid
from experiments.report import grid_of, may_replace, unfinished, write_report
from experiments.suites import (CONTINUOUS_RUNNABLE, METHODS, ROOT, SEEDS, SUITE_OUT, SUITE_TASKS, plan_cells,
                                plan_runs, resolve_suite, suite_home, task_threshold)

TITLES = {"paper": "StepScorer: the paper's Tables 1 and 2, and the established ways of using the same teacher",
          "sparse": "StepScorer: sparse and delayed rewards", "teacher": "StepScorer: is PRM worth its teacher?",
          "continuous": "StepScorer: continuous actions with a TD3 critic teacher", "controls": "StepScorer: why PRM works where it works",
          "tuning": "StepScorer: every method tuned with the same budget",
          "minigrid": "StepScorer: MiniGrid, sparse rewards, two teachers a task",
          "mujoco": "StepScorer: MuJoCo, continuous control, two teachers a task"}
SECTIONS = {"paper": (sections.paper_tables, sections.ranking, sections.costs, sections.curves),
            "sparse": (sections.teachers, sections.ranking, sections.aggregate, studies.alpha_beside_one, sections.training,
                       sections.curves),
            "teacher": (studies.study_teachers_table, studies.strength, studies.budget, studies.study_alpha),
            "continuous": (sections.teachers, continuous.normalised_baseline, sections.ranking, sections.aggregate, continuous.regret_scale,
                           continuous.regret_sweep,
                           sections.training, sections.curves),
            "controls": (sections.teachers, studies.controls), "tuning": (studies.tuning,),
            "minigrid": (sections.teachers, sections.ranking, sections.aggregate, studies.variants, sections.training, sections.curves),
            "mujoco": (sections.teachers, continuous.normalised_baseline, sections.ranking, sections.aggregate, studies.variants,
                       sections.training, sections.curves)}


@dataclass
class Args:
    suite: Literal["paper", "sparse", "teacher", "continuous", "controls", "tuning", "minigrid", "mujoco"] = "paper"
    """the study: paper (Tables 1-2 and the peers on LunarLander), sparse (MountainCar, Acrobot, LunarLander with a delayed reward),
    teacher (LunarLander: teachers of graded strength, matched budgets, alpha), continuous (LunarLanderContinuous and Pendulum
    with TD3 teachers, the regret's alpha and options), controls (PRM taken apart on LunarLander, delayed and MountainCar) or
    tuning (each method's tune.py best config from results/tuning/{method}.json beside its defaults), minigrid (three MiniGrid
    tasks, needs .[minigrid]) or mujoco (Hopper and HalfCheetah, needs .[mujoco]), each task with a strong and a mid teacher"""
    methods: tuple[str, ...] | None = None
    """methods: ppo, prm, physics, prm+physics, pbrs, kickstart, jsrl, hurl, bc, bc-only, qdagger, sb3-ppo (the SB3 peer, needs
    the bench extra);
    default: the suite's"""
    seeds: tuple[int, ...] = SEEDS
    """seeds of every cell (the paper's five and five fixed others)"""
    confirmation_seeds: tuple[int, ...] | None = None
    """tuning suite: every default and tuned cell runs at these seeds too, which neither the studies nor --seeds use; default
    experiments/suites.py's CONFIRMATION_SEEDS (21..30), chosen once (other suites: none)"""
    total_timesteps: int | None = None
    """the student's environment steps a run; default the suite's (200k; mujoco 300k)"""
    alpha: float = 1.0
    """weight of the teacher's score of the suite's PRM and PBRS cells; the sweeps set their own"""
    teacher: str | None = None
    """teacher file of the suite's teacher-using cells (one task only); default each task's teachers/{env_id}.pt"""
    workers: int = os.cpu_count() or 1
    """processes at a time on this machine (one torch thread each)"""
    seeds_per_process: int = 5
    """seeds one process trains at once (a PPO script's --seeds; each seed is still its own run, resumed on its own)"""
    runs_dir: str | None = None
    """where the runs' folders go, one for every suite (a run whose folder holds a finished run of the same command is not
    rerun); default runs/reproduce"""
    out_dir: str | None = None
    """where the report goes; default the suite's results/{paper, sparse, teacher_study, continuous, controls, tuning} for its own
    grid (its methods, seeds, steps, alpha, teacher and statistics' flags at their defaults), else {runs_dir}/reports/{suite}"""
    window: int = 100
    """episodes of the moving average for 'solved' (metric 1) and stability (metric 3)"""
    threshold: float | None = None
    """raw return counted as solved; default: each task's (the env's reward_threshold, or the suite's own)"""
    report_only: bool = False
    """run nothing; write the report from the finished runs, or from the committed archive where the runs folder lacks them"""
    overwrite: bool = False
    """replace the report in --out-dir even where it is another grid's, or this grid's from more runs (without it a report
    replaces only the same grid's, from all its runs)"""
    ray: str | None = None
    """address of an existing Ray cluster to run the grid on (needs `pip install -e .[ray]`), e.g. 127.0.0.1:6379"""
    matched_budget_steps: int = 1_000_000
    """teacher suite: env steps of the PPO-alone runs read off at each teacher's budget (its cost + the student's steps)"""
    bootstrap_resamples: int = 20_000
    """resamples of the percentile bootstrap for the confidence intervals"""


def check_args(args: Args):
    """Refuse, in one line and before any run starts, what would fail later: unknown methods, bad numbers, a missing optional
    dependency, a missing or foreign teacher."""
    resolve_out_dir(args)
    resolve_suite(args)
    if not args.methods:
        raise UserError(f"--methods needs at least one method; choose from {', '.join(METHODS)}")
    unknown = [m for m in args.methods if m not in METHODS]
    if unknown:
        raise UserError(f"unknown method {unknown[0]!r}; choose from {', '.join(METHODS)}")
    check_flags(args, positive=("workers", "seeds_per_process", "total_timesteps", "window", "bootstrap_resamples", "matched_budget_steps"))
    if not args.seeds or len(set(args.seeds)) != len(args.seeds):
        raise UserError(f"--seeds must be distinct and not empty, not {args.seeds}")
    if len(set(args.confirmation_seeds)) != len(args.confirmation_seeds) or set(args.confirmation_seeds) & set(args.seeds):
        raise UserError(f"--confirmation-seeds must be distinct and apart from --seeds, not {args.confirmation_seeds}")
    args.tuned = studies.load_tuned(args) if args.suite == "tuning" else {}  # the flags checked first: their errors need no study
    if args.teacher is not None and len(SUITE_TASKS[args.suite]) > 1:
        raise UserError(f"--teacher is for a suite of one task; the {args.suite} suite takes each task's teachers/{{env_id}}.pt")
    for module, why in (("stable_baselines3", "sb3-ppo" in args.methods), ("ray", args.ray is not None)):
        if why and not args.report_only and importlib.util.find_spec(module) is None:
            raise UserError(f"{'sb3-ppo' if module == 'stable_baselines3' else '--ray'} needs {module}: pip install -e "
                            f".[{'bench' if module == 'stable_baselines3' else 'ray'}] (nothing was run)")
    if args.ray and not args.report_only:
        from experiments.ray_backend import probe

        probe(args.ray)
    for task in SUITE_TASKS[args.suite]:
        task_threshold(task, args)
        missing = [m for m in args.methods if task.continuous and m not in CONTINUOUS_RUNNABLE]
        if missing:
            raise UserError(f"{missing[0]} has no continuous-action script for {task.env_id}; the continuous methods are "
                            f"{', '.join(CONTINUOUS_RUNNABLE)}")
        if not args.report_only:
            make_env(task.env_id).close()  # a missing extra (MiniGrid, MuJoCo) refused in one line, before any run
    if not args.report_only:
        from common.teacher import load_critic_teacher, load_teacher

        for cell in plan_cells(args):  # a missing or bad teacher is refused now, not dozens of runs later
            if cell.teacher_file:
                meta = (load_critic_teacher if cell.task.continuous else load_teacher)(os.path.join(ROOT, cell.teacher_file))[1]
                if meta["env_id"] != cell.task.env_id:
                    raise UserError(f"{cell.teacher_file} is a teacher for {meta['env_id']}, not for {cell.task.env_id}")


def resolve_out_dir(args: Args):
    """A grid that is not its suite's own (other methods, seeds, steps, ...) reports into a scratch folder beside its runs by
    default, never over the suite's committed report (main says so in one line); a scratch folder under results/ or teachers/
    is not scratch."""
    if args.out_dir is not None:
        return
    own = grid_of(resolve_suite(Args(suite=args.suite)))
    this = resolve_suite(copy.copy(args))
    args.differ = [name for name, value in grid_of(this).items() if value != own.get(name)]
    if args.differ:
        args.out_dir = os.path.join(this.runs_dir, "reports", args.suite)
        kept = [os.path.join(ROOT, "results"), os.path.join(ROOT, "teachers")]
        args.scratch_out = not any(os.path.commonpath([os.path.abspath(args.out_dir), k]) == k for k in kept)


def restore_finished(runs: list, args: Args):
    """A grid an earlier session left unfinished resumes on a fresh clone: the finished runs its committed report's archive holds
    (this report's, else its suite's) are restored to --runs-dir and not run again. A finished report's runs are not: its suite's
    command reproduces them."""
    commands = {run.name: " ".join(run.command) for run in runs}
    for folder in dict.fromkeys([args.out_dir, suite_home(args.suite)]):
        if not unfinished(folder):
            continue
        restored = store.restore_runs(os.path.join(folder, store.ARCHIVE), args.runs_dir, commands)
        if restored:
            print(f"{len(restored)} finished runs of an unfinished grid restored to {args.runs_dir} from "
                  f"{os.path.relpath(os.path.join(folder, store.ARCHIVE), ROOT)}")


def main(args: Args):
    made_by = provenance()  # read now: later edits to the work tree must not change what made this report
    resolve_out_dir(args)
    resolve_suite(args)
    if getattr(args, "differ", None):
        print(f"this grid is not the {args.suite} suite's own ({', '.join(cli.flag(d) for d in args.differ)} differ): its report "
              f"goes to {args.out_dir}, not {SUITE_OUT[args.suite]}")
    writable_dir(args.out_dir, "--out-dir")  # before the grid, not after it
    may_replace(args)  # another grid's report in --out-dir is refused now, not after the grid has run
    # the grid owns its runs folder; a report only reads finished runs (summary.json is written last), so it needs no lock
    lock = None if args.report_only else GridLock(writable_dir(args.runs_dir, "--runs-dir"))
    try:
        runs = plan_runs(args)
        if not args.report_only:
            restore_finished(runs, args)
        grid_seconds, failed = (None, []) if args.report_only else run_grid(runs, args, made_by["code_version"])
        rows = write_report(args, grid_seconds, made_by, SECTIONS[args.suite], TITLES[args.suite])
        readme.update(args)
    finally:
        if lock is not None:
            lock.release()
    if failed:
        raise RunError(f"{len(failed)} of {len(runs)} runs failed ({', '.join(name for name, _ in failed[:3])}"
                       f"{', ...' if len(failed) > 3 else ''}); the report lists them, their logs say why")
    if not args.report_only:
        raise_if_drained(runs, args.runs_dir)
    return rows


if __name__ == "__main__":
    run_command(main, parse_args(Args), check_args, "stopped; finished runs are kept and will not be rerun")
