"""Reproduce the StepScorer paper: Table 1, Table 2 (ablation) and the learning-curve figure, over 5 seeds.

Runs every method x seed as its own process (--workers at a time, one torch thread each), then writes
the report under --out-dir from the runs' episode files: a markdown table beside the paper's claims,
a CSV of per-run metrics, and PNG learning curves. Finished runs are found again and not rerun, so a
stopped reproduction resumes where it stopped; a failed run is reported and does not stop the others.

    python reproduce.py                                  # the paper's grid: 5 methods x 5 seeds x 200k steps
    python reproduce.py --methods ppo sb3-ppo --out-dir results/baseline_vs_sb3
    python reproduce.py --report-only                    # rewrite the report from finished runs
    python reproduce.py --suite sparse                   # sparse and delayed rewards: results/sparse
    python reproduce.py --suite teacher                  # teacher strength, cost and alpha: results/teacher_study
    python reproduce.py --suite continuous               # continuous actions, TD3 teachers, 2 tasks: results/continuous
"""

import contextlib
import csv
import ctypes
import datetime
import fcntl
import itertools
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np

from common.checkpoint import provenance
from common.evaluate import PERIODIC_EVAL_SEED_OFFSET, read_evaluations
from common.cli import RunError, UserError, check_flags, parse_args, raise_if_stopped, run_command, warn
from common.metrics import (SUMMARY_FILE, episodes_to_solve, final_average, moving_average, read_episodes, stability, steps_to_solve,
                            writable_dir)
from common.teacher import default_teacher, find_teacher, load_critic_teacher, load_teacher

ROOT = os.path.dirname(os.path.abspath(__file__))


@dataclass(frozen=True)
class Method:
    label: str
    command: tuple  # script and its flags
    uses_teacher: bool
    paper_solve: str = ""  # the paper's "episodes to solve" (Tables 1 and 2)
    paper_final: str = ""  # the paper's "final average reward" (Table 1)
    teacher_acts: bool = False  # the teacher acts in some training episodes: their returns are not the student's


METHODS = {
    "ppo": Method("PPO (baseline)", ("ppo_baseline.py",), False, ">550", "140 ± 15"),
    "prm": Method("PPO + PRM (regret)", ("ppo_prm.py", "--score", "regret"), True, "~350", "300 ± 20"),
    "physics": Method("Physics heuristics only", ("ppo_prm.py", "--score", "physics"), False, "~400"),
    "prm+physics": Method("PRM (regret + physics)", ("ppo_prm.py", "--score", "regret+physics"), True, "~350"),
    "pbrs": Method("PBRS, Phi(s) = max_a Q(s,a)", ("ppo_prm.py", "--score", "pbrs"), True),
    "kickstart": Method("Kickstarting (distillation)", ("ppo_kickstart.py",), True),
    "jsrl": Method("JSRL (teacher guides, curriculum)", ("ppo_jsrl.py",), True, teacher_acts=True),
    "sb3-ppo": Method("SB3 PPO (peer, same config)", ("benchmarks/sb3_peers.py", "--algo", "ppo"), False),
}
DEFAULT_METHODS = ("ppo", "prm", "physics", "prm+physics", "pbrs", "kickstart", "jsrl")
COLORS = {"ppo": "tab:blue", "prm": "tab:orange", "physics": "tab:green", "prm+physics": "tab:red", "pbrs": "tab:purple",
          "kickstart": "tab:brown", "jsrl": "tab:pink", "sb3-ppo": "tab:gray"}


@dataclass(frozen=True)
class Task:
    """An env and the reward the learner sees; every score reported is the env's raw return."""

    env_id: str
    reward_mode: str = "dense"
    why: str = ""  # one line on what the task tests, for the report
    continuous: bool = False  # continuous actions: each method's continuous script (CONTINUOUS_SCRIPTS) and a TD3 critic teacher
    threshold: float | None = None  # the raw return counted as solved, for an env with no reward_threshold

    @property
    def name(self) -> str:
        return self.env_id + ("-delayed" if self.reward_mode == "delayed" else "")

    def flags(self) -> list:
        return ["--env-id", self.env_id] + (["--reward-mode", self.reward_mode] if self.reward_mode != "dense" else [])


SUITES = {
    "paper": (Task("LunarLander-v3"),),
    "sparse": (
        Task("MountainCar-v0", why="sparse: -1 a step until the goal, so no reward tells a good step from a bad one"),
        Task("Acrobot-v1", why="sparse, the control case: -1 a step until the swing-up, but PPO learns it alone"),
        Task("LunarLander-v3", "delayed", why="delayed: the episode's summed reward paid at its last step, 0 before"),
    ),
}
SUITES["teacher"] = SUITES["paper"]
SUITES["continuous"] = (Task("LunarLanderContinuous-v3", why="continuous actions, a TD3 critic teacher: the max over actions is taken as Q(s, mu(s)), "
                             "the teacher's own action", continuous=True),
                      Task("Pendulum-v1", why="continuous and fast, a second task: swing up and hold, every step costs", continuous=True,
                           threshold=-200.0))  # no reward_threshold: -200 is ours, about where TD3 and SAC end
# the continuous-action fork of each script that has one, and the methods it runs (its --score choices)
CONTINUOUS_SCRIPTS = {"ppo_baseline.py": "ppo_continuous.py", "ppo_prm.py": "ppo_prm_continuous.py"}
CONTINUOUS_METHODS = ("ppo", "prm", "pbrs")
CONTINUOUS_LABELS = {"prm": "PPO + PRM (regret, max from Q(s, mu(s)))", "pbrs": "PBRS, Phi(s) = Q(s, mu(s))"}
SUITE_METHODS = {"paper": DEFAULT_METHODS, "sparse": ("ppo", "prm", "pbrs", "kickstart", "jsrl"),
                 "teacher": ("ppo", "prm", "pbrs", "kickstart", "jsrl"), "continuous": CONTINUOUS_METHODS}
# The teacher study (LunarLander): rungs of teachers/ladder (one DQN run's snapshots, tested; bad, weak, near the paper's
# 75% solved rate) beside the shipped teacher, every teacher-using method with each; PRM's alpha swept with the shipped
# teacher and with the weak rung; PPO alone for --matched-budget-steps, read off at each teacher's cost + the student's steps.
LADDER_RUNGS = (10_000, 100_000, 300_000)
WEAK_RUNG = 100_000
ALPHAS = (0.1, 0.3, 1.0, 3.0, 10.0)
WEAK_ALPHAS = (0.3, 1.0, 3.0)
# The student alone, evaluated during training by every PPO script (SB3 runs have no such evaluation)
EVAL_INTERVAL, EVAL_EPISODES = 10_240, 10
EVAL_FLAGS = ("--eval-interval", str(EVAL_INTERVAL), "--eval-episodes", str(EVAL_EPISODES))
EVAL_WINDOW = 3  # evaluations (of 10 episodes each) in the student-only moving average


@dataclass
class Args:
    suite: Literal["paper", "sparse", "teacher", "continuous"] = "paper"
    """the study: paper (Tables 1-2 on LunarLander), sparse (MountainCar, Acrobot and LunarLander with a delayed reward),
    teacher (LunarLander: teachers of graded strength, alpha swept, PPO alone at matched budgets) or continuous
    (LunarLanderContinuous with a TD3 teacher)"""
    methods: tuple[str, ...] | None = None
    """methods to run: ppo, prm, physics, prm+physics, pbrs, kickstart, jsrl, sb3-ppo (the SB3 peer, needs the bench extra);
    default: the suite's (paper: all but sb3-ppo; sparse: ppo prm pbrs kickstart jsrl)"""
    seeds: tuple[int, ...] = (42, 100, 250, 500, 1000)
    """seeds of every method (the paper's five)"""
    total_timesteps: int = 200_000
    """environment steps of each run"""
    alpha: float = 1.0
    """weight of the teacher's score (prm, prm+physics, pbrs); the teacher suite's alpha sweep sets its own"""
    teacher: str | None = None
    """teacher file for the methods that use one (paper suite only); default teachers/{env_id}.pt of each task"""
    workers: int = os.cpu_count() or 1
    """runs at a time on this machine (one torch thread each)"""
    runs_dir: str | None = None
    """where the runs' folders go (a run whose folder holds a finished run of the same command is not rerun); default
    runs/reproduce (paper and teacher suites: the teacher study's cells that are paper-grid runs are those runs) or runs/{suite}"""
    out_dir: str | None = None
    """where the report goes: report.md, runs.csv, figures; default results (paper suite) or results/{suite}"""
    window: int = 100
    """episodes of the moving average for 'solved' (metric 1) and stability (metric 3)"""
    threshold: float | None = None
    """raw return at which the moving average counts as solved; default: the env's reward_threshold (LunarLander: 200)"""
    report_only: bool = False
    """do not run anything; write the report from the finished runs"""
    ray: str | None = None
    """address of an existing Ray cluster to run the grid on (needs `pip install -e .[ray]`), e.g. 127.0.0.1:6379"""
    matched_budget_steps: int = 1_000_000
    """teacher suite: env steps of the PPO-alone runs read off at each teacher's budget (its cost + the student's steps)"""
    bootstrap_resamples: int = 20_000
    """resamples of the stratified bootstrap for the confidence intervals"""


@dataclass
class Run:
    method: str
    seed: int
    name: str
    command: list
    task: Task = SUITES["paper"][0]
    teacher: str | None = None  # the teacher file of a teacher-using method (repo-relative)
    alpha: float | None = None  # ppo_prm.py's --alpha
    total_timesteps: int | None = None

    def folder(self, runs_dir):
        return os.path.join(runs_dir, self.name)


def repo_relative(path: str) -> str:
    """A path inside the repo relative to its root (runs start there, locally and on Ray), else absolute."""
    relative = os.path.relpath(os.path.abspath(path), ROOT)
    return os.path.abspath(path) if relative.startswith("..") else relative


def resolve_suite(args: Args) -> Args:
    """Fill the flags left at None with the suite's defaults (in place; calling it twice changes nothing)."""
    if args.methods is None:
        args.methods = SUITE_METHODS[args.suite]
    if args.runs_dir is None:
        args.runs_dir = "runs/reproduce" if args.suite in ("paper", "teacher") else f"runs/{args.suite}"
    if args.out_dir is None:
        args.out_dir = {"paper": "results", "teacher": "results/teacher_study"}.get(args.suite, f"results/{args.suite}")
    if args.suite == "paper":
        args.teacher = args.teacher or default_teacher(SUITES["paper"][0].env_id)
        args.threshold = env_threshold(SUITES["paper"][0].env_id) if args.threshold is None else args.threshold
    return args


def env_threshold(env_id: str) -> float:
    import gymnasium as gym

    threshold = gym.spec(env_id).reward_threshold
    if threshold is None:
        raise UserError(f"{env_id} has no reward_threshold: give --threshold")
    return float(threshold)


def task_teacher(task: Task, args: Args) -> str:
    return args.teacher if args.suite == "paper" else find_teacher(None, task.env_id)


def load_task_teacher(task: Task, path: str) -> dict:
    """The teacher file's metadata, loaded (and so checked) as the kind the task needs: a DQN or a TD3 critic teacher."""
    return (load_critic_teacher if task.continuous else load_teacher)(path)[1]


def task_threshold(task: Task, args: Args) -> float:
    if args.threshold is not None:
        return args.threshold
    return task.threshold if task.threshold is not None else env_threshold(task.env_id)


def make_run(method: str, seed: int, name: str, task: Task, steps: int, task_flags: list, teacher: str | None, alpha: float) -> Run:
    spec = METHODS[method]
    script = CONTINUOUS_SCRIPTS[spec.command[0]] if task.continuous else spec.command[0]
    command = [script, *spec.command[1:], "--seed", str(seed), "--total-timesteps", str(steps), "--threads", "1", *task_flags]
    teacher = repo_relative(teacher) if spec.uses_teacher else None
    alpha = alpha if spec.uses_teacher and spec.command[0] == "ppo_prm.py" else None  # the continuous fork takes it too
    if spec.uses_teacher:
        command += ([] if alpha is None else ["--alpha", repr(alpha)]) + ["--teacher", teacher]
    if spec.command[0] != "benchmarks/sb3_peers.py":
        command += ["--progress-interval", "30", *EVAL_FLAGS]
    return Run(method, seed, name, command, task, teacher, alpha, steps)


def plan_runs(args: Args) -> list:
    if args.suite == "teacher":
        return plan_teacher_study(args)
    runs = []
    for task in SUITES[args.suite]:
        for method in args.methods:
            for seed in args.seeds:
                # the paper suite keeps its run names and commands, so its finished runs are found again
                name = f"{method}__seed{seed}" if args.suite == "paper" else f"{task.name}__{method}__seed{seed}"
                runs.append(make_run(method, seed, name, task, args.total_timesteps, task.flags() if args.suite != "paper" else [],
                                     task_teacher(task, args), args.alpha))
    return runs


def ladder_teacher(step: int) -> str:
    return os.path.join(ROOT, "teachers", "ladder", f"LunarLander-v3_step{step}.pt")


def study_teachers() -> list:
    """The teacher study's teachers, weakest first: the ladder's rungs, then the shipped teacher."""
    return [ladder_teacher(step) for step in LADDER_RUNGS] + [default_teacher(SUITES["teacher"][0].env_id)]


def teacher_label(path: str) -> str:
    """A teacher's short name: its ladder rung (step10000) or 'shipped'."""
    stem = os.path.splitext(os.path.basename(path))[0]
    return stem.split("_")[-1] if "_step" in stem else "shipped"


def plan_teacher_study(args: Args) -> list:
    """Every cell of the teacher study, over args.seeds: (method, teacher, alpha, steps). A cell that is a paper-grid run
    (the shipped teacher, alpha 1, the paper's steps; or PPO) has the paper grid's name and command, so it is that run."""
    task = SUITES["teacher"][0]
    teachers = study_teachers()
    shipped, weak = teachers[-1], ladder_teacher(WEAK_RUNG)
    users = [m for m in args.methods if METHODS[m].uses_teacher]
    # the long runs first, so that they do not trail the grid
    cells = [("ppo", None, None, args.matched_budget_steps), ("ppo", None, None, args.total_timesteps)] if "ppo" in args.methods else []
    cells += [(m, t, args.alpha, args.total_timesteps) for t in teachers for m in users]
    if "prm" in args.methods:
        cells += [("prm", shipped, a, args.total_timesteps) for a in ALPHAS if a != args.alpha]
        cells += [("prm", weak, a, args.total_timesteps) for a in WEAK_ALPHAS if a != args.alpha]
    runs = []
    for method, teacher, alpha, steps in cells:
        for seed in args.seeds:
            run = make_run(method, seed, "", task, steps, [], teacher, alpha)
            paper = steps == args.total_timesteps and (run.teacher is None or (run.teacher == repo_relative(shipped) and run.alpha in (None, 1.0)))
            if paper:
                run.name = f"{method}__seed{seed}"
            else:
                parts = [teacher_label(teacher) if teacher else f"{steps // 1000}k"] + [method] + ([f"alpha{alpha:g}"] if run.alpha is not None else [])
                run.name = "teacher_study/" + "__".join(parts) + f"__seed{seed}"
            runs.append(run)
    return runs


def is_finished(run: Run, runs_dir: str) -> bool:
    """A run is finished when it wrote its summary and was made by the same command."""
    folder = run.folder(runs_dir)
    command_file = os.path.join(folder, "command.txt")
    if not (os.path.exists(os.path.join(folder, SUMMARY_FILE)) and os.path.exists(command_file)):
        return False
    with open(command_file) as f:
        return f.read().strip() == " ".join(run.command)


def mark_finished(run: Run, runs_dir: str):
    """Record the command that made a run that succeeded: what is_finished compares against."""
    with open(os.path.join(run.folder(runs_dir), "command.txt"), "w") as f:
        f.write(" ".join(run.command) + "\n")


def run_code_version(run: Run, runs_dir: str) -> str:
    with open(os.path.join(run.folder(runs_dir), SUMMARY_FILE)) as f:
        return json.load(f).get("code_version", "unknown")


def full_command(run: Run, runs_dir: str) -> list:
    return [sys.executable, *run.command, "--runs-dir", os.path.abspath(runs_dir), "--run-name", run.name]


class GridLock:
    """One reproduce.py at a time in a runs folder: an exclusive lock on its .reproduce.lock, which holds the owner's pid.

    Two grids in one folder would run every job twice and read each other's half-written files. The kernel
    drops the lock when its owner dies, even by SIGKILL, so a dead owner's lock is simply taken over.
    """

    def __init__(self, runs_dir: str):
        self.path = os.path.join(runs_dir, ".reproduce.lock")
        self.file = open(self.path, "a+")
        try:
            fcntl.flock(self.file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self.file.seek(0)
            owner = self.file.read().strip() or "unknown"
            self.file.close()
            raise UserError(f"{runs_dir} is in use by another reproduce.py (pid {owner}); let it finish, stop it, or use another --runs-dir")
        self.file.seek(0)
        self.file.truncate()
        self.file.write(f"{os.getpid()}\n")
        self.file.flush()

    def release(self):
        self.file.close()  # closing drops the lock


_LIBC = ctypes.CDLL(None)  # loaded before any fork: the child only calls it


def die_with_parent():
    """In a run's process, before it starts: the kernel sends it SIGTERM when reproduce.py dies, even by SIGKILL."""
    if hasattr(_LIBC, "prctl"):  # Linux; elsewhere a killed grid can leave its runs going
        _LIBC.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def start_run(run: Run, runs_dir: str) -> subprocess.Popen:
    """The run's process, in its own process group. Its folder is emptied first, so a rerun never mixes with old files."""
    folder = run.folder(runs_dir)
    shutil.rmtree(folder, ignore_errors=True)
    os.makedirs(folder)
    with open(os.path.join(folder, "log.txt"), "w") as log:
        return subprocess.Popen(full_command(run, runs_dir), cwd=ROOT, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                                env={**os.environ, "OMP_NUM_THREADS": "1"}, start_new_session=True, preexec_fn=die_with_parent)


def stop_runs(procs, grace: float = 15.0):
    """SIGTERM to every running run (each stops at its next safe point and keeps its log), SIGKILL after grace seconds."""
    for proc in procs:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
    deadline = time.time() + grace
    for proc in procs:
        try:
            proc.wait(timeout=max(0.1, deadline - time.time()))
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def run_processes(runs: list, args: Args, on_done):
    """Run the runs as processes, --workers at a time. A stop (Ctrl-C, SIGTERM) starts no more runs and stops
    the running ones within seconds; finished runs are kept."""
    queue, running = list(runs), {}
    try:
        while queue or running:
            raise_if_stopped()
            while queue and len(running) < args.workers:
                run = queue.pop(0)
                running[start_run(run, args.runs_dir)] = run
            for proc in [p for p in running if p.poll() is not None]:
                run = running.pop(proc)
                if proc.returncode == 0:
                    mark_finished(run, args.runs_dir)
                on_done(run, proc.returncode, os.path.join(run.folder(args.runs_dir), "log.txt"))
            on_done(None, None, None)
            time.sleep(0.2)
    finally:
        stop_runs(list(running))


def remote_run(command: list, run_name: str) -> tuple:
    """Executed as a Ray task: run one command in a scratch folder, return (code, {file: bytes})."""
    import tempfile

    with tempfile.TemporaryDirectory() as scratch:
        proc = subprocess.run([sys.executable, *command, "--runs-dir", scratch, "--run-name", run_name],
                              capture_output=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
        files = {"log.txt": proc.stdout + proc.stderr}
        folder = os.path.join(scratch, run_name)
        for dirpath, _, filenames in os.walk(folder):
            for filename in filenames:
                path = os.path.join(dirpath, filename)
                with open(path, "rb") as f:
                    files[os.path.relpath(path, folder)] = f.read()
        return proc.returncode, files


def run_on_ray(runs: list, args: Args, on_done):
    """Submit every run as a Ray task (the repo is shipped as the working dir) and write back its files."""
    try:
        import ray
    except ImportError:
        raise UserError("--ray needs ray: pip install -e .[ray]")
    excludes = ["runs/", "results/", ".git/", ".venv/", "*.png"]
    ray.init(address=args.ray, runtime_env={"working_dir": ROOT, "excludes": excludes}, log_to_driver=False)
    task = ray.remote(num_cpus=1)(remote_run)
    pending = {task.remote(run.command, run.name): run for run in runs}
    try:
        while pending:
            raise_if_stopped()
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=5.0)
            for ref in ready:
                run = pending.pop(ref)
                code, files = ray.get(ref)
                folder = run.folder(args.runs_dir)
                shutil.rmtree(folder, ignore_errors=True)
                for rel, data in files.items():
                    os.makedirs(os.path.dirname(os.path.join(folder, rel)), exist_ok=True)
                    with open(os.path.join(folder, rel), "wb") as f:
                        f.write(data)
                if code == 0:
                    mark_finished(run, args.runs_dir)
                on_done(run, code, os.path.join(folder, "log.txt"))
            on_done(None, None, None)
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
        ray.shutdown()


class Progress:
    """One line over the whole grid: done, running, failed, elapsed and an estimate of what remains."""

    def __init__(self, total: int, workers: int):
        self.total, self.workers, self.done, self.failed, self.start = total, workers, 0, [], time.time()
        self.last_print = 0.0

    def update(self, run=None, code=None, log_path=None):
        if run is not None:
            self.done += 1
            if code != 0:
                self.failed.append((run.name, log_path))
                print(f"\nrun {run.name} failed (exit {code}); its log: {log_path}", flush=True)
        if run is None and time.time() - self.last_print < 10:
            return
        self.last_print = time.time()
        elapsed = time.time() - self.start
        running = min(self.workers, self.total - self.done)
        remaining = elapsed / self.done * (self.total - self.done) if self.done else float("nan")
        print(f"[reproduce] {self.done}/{self.total} done, {running} running, {len(self.failed)} failed | "
              f"elapsed {elapsed / 60:5.1f} min | remaining ~{remaining / 60:5.1f} min", flush=True)


def run_grid(runs: list, args: Args, code_version: str) -> tuple:
    """Run the grid's unfinished runs: (their wall time in seconds, None when none was left to run; failed runs)."""
    todo = [run for run in runs if not is_finished(run, args.runs_dir)]
    print(f"{len(runs) - len(todo)} of {len(runs)} runs already finished; running {len(todo)} "
          f"{'on Ray at ' + args.ray if args.ray else f'with {args.workers} workers'}", flush=True)
    older = [run.name for run in runs if run not in todo and run_code_version(run, args.runs_dir) != code_version]
    if older:
        warn(f"{len(older)} finished run(s) ({', '.join(older[:3])}{', ...' if len(older) > 3 else ''}) were made by "
             f"other code versions than this one ({code_version}); they are reused as they are: delete their folders to rerun them")
    if not todo:
        return None, []
    progress = Progress(len(todo), args.workers)
    if args.ray:
        run_on_ray(todo, args, progress.update)
    else:
        run_processes(todo, args, progress.update)
    return time.time() - progress.start, progress.failed


# ---------------------------------------------------------------- the report


def run_metrics(run: Run, args: Args, teacher_steps: int) -> dict:
    folder = run.folder(args.runs_dir)
    episodes = read_episodes(folder)
    returns = episodes["return"]
    threshold = task_threshold(run.task, args)
    solve_episode, solved = episodes_to_solve(returns, threshold, args.window)
    with open(os.path.join(folder, SUMMARY_FILE)) as f:
        summary = json.load(f)
    student_steps = int(summary["global_step"])
    solve_step, _ = steps_to_solve(returns, episodes["global_step"], student_steps, threshold, args.window)
    return dict(task=run.task.name, method=run.method, seed=run.seed, episodes=len(returns), episodes_to_solve=solve_episode, solved=solved,
                env_steps_to_solve=solve_step,
                final_100_return=final_average(returns, args.window), stability=stability(returns, args.window),
                **student_alone_metrics(folder, student_steps, threshold),
                guided_share=episodes["guided_steps"].sum() / student_steps if "guided_steps" in episodes else 0.0,
                student_env_steps=student_steps,
                env_steps_with_teacher=student_steps + (teacher_steps if METHODS[run.method].uses_teacher else 0),
                sps=summary.get("sps"), seconds=round(summary.get("seconds", float("nan")), 1),
                eval_env_steps=summary.get("eval_env_steps", 0),
                code_version=summary.get("code_version", "unknown"), cpu=summary.get("cpu", "unknown"))


def student_alone_metrics(folder: str, student_steps: int, threshold: float) -> dict:
    """From eval.csv: the final return of the student alone (mean of the last EVAL_WINDOW evaluations' episodes) and
    the env step of the first evaluation at which that moving mean reaches threshold (censored at the run's steps)."""
    evaluations = read_evaluations(folder)
    if not evaluations:
        return dict(eval_final_return=float("nan"), eval_steps_to_solve=student_steps, eval_solved=False)
    steps = sorted(evaluations)
    pooled = [np.concatenate([evaluations[s] for s in steps[max(0, k - EVAL_WINDOW + 1): k + 1]]).mean() for k in range(len(steps))]
    hits = [k for k in range(EVAL_WINDOW - 1, len(steps)) if pooled[k] >= threshold]
    return dict(eval_final_return=float(pooled[-1]), eval_steps_to_solve=steps[hits[0]] if hits else student_steps, eval_solved=bool(hits))


def return_at_budget(evaluations: dict, budget: int) -> tuple:
    """A run's student-alone return as it stood at env step budget: the mean of the episodes of its last EVAL_WINDOW
    evaluations made at or before budget (the final return, cut at the budget); NaN before EVAL_WINDOW of them.
    Returns (value, censored): censored when the run ended before the budget, so the value is its last one, a run with
    fewer steps than the budget."""
    steps = [step for step in sorted(evaluations) if step <= budget]
    if len(steps) < EVAL_WINDOW:
        return float("nan"), False
    return float(np.concatenate([evaluations[step] for step in steps[-EVAL_WINDOW:]]).mean()), budget > max(evaluations)


def iqm_with_ci(values: np.ndarray, resamples: int, seed: int = 0):
    """Interquartile mean and its 95% percentile-bootstrap CI (rliable's definitions; one task, so the
    stratified bootstrap resamples the runs of that task)."""
    from scipy import stats

    values = np.asarray(values, float)
    iqm = stats.trim_mean(values, 0.25)
    if len(values) < 2:
        return iqm, (np.nan, np.nan)
    res = stats.bootstrap((values,), lambda x, axis: stats.trim_mean(x, 0.25, axis=axis), n_resamples=resamples,
                          confidence_level=0.95, method="percentile", random_state=seed)
    return iqm, (res.confidence_interval.low, res.confidence_interval.high)


def probability_of_improvement(x: np.ndarray, y: np.ndarray, resamples: int, seed: int = 0):
    """P(X > Y) + P(X = Y) / 2 over runs of X and Y (rliable's definition, via Mann-Whitney U), with a
    95% percentile-bootstrap CI resampling each method's runs."""
    from scipy import stats

    def poi(a, b, axis=-1):
        a, b = np.expand_dims(a, -1), np.expand_dims(b, -2)
        return ((a > b) + 0.5 * (a == b)).mean(axis=(-1, -2))

    x, y = np.asarray(x, float), np.asarray(y, float)
    point = stats.mannwhitneyu(x, y).statistic / (len(x) * len(y))
    if len(x) < 2 or len(y) < 2:
        return point, (np.nan, np.nan)
    res = stats.bootstrap((x, y), poi, n_resamples=resamples, confidence_level=0.95, method="percentile", random_state=seed)
    return point, (res.confidence_interval.low, res.confidence_interval.high)


def mann_whitney_exact_p(x: np.ndarray, y: np.ndarray) -> float:
    """Two-sided p-value of the Mann-Whitney U test, exact: U over every split of the pooled runs into groups
    of len(x) and len(y) (252 splits for 5 against 5), ties counted half; no normal approximation."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    pooled, n = np.concatenate([x, y]), len(x)
    if math.comb(len(pooled), n) > 200_000:
        raise ValueError("too many runs for the exact test")

    def u(a, b):
        return ((a[:, None] > b[None, :]) + 0.5 * (a[:, None] == b[None, :])).sum()

    center = n * len(y) / 2
    observed = abs(u(x, y) - center)
    splits = [np.isin(np.arange(len(pooled)), c) for c in itertools.combinations(range(len(pooled)), n)]
    extreme = [abs(u(pooled[s], pooled[~s]) - center) >= observed - 1e-9 for s in splits]
    return float(np.mean(extreme))


def per_seed(values) -> str:
    return ", ".join(f"{x:.1f}" for x in values)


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


def fmt_solve(rows: list, key: str = "episodes_to_solve", scale: float = 1.0, unit: str = "", solved_key: str = "solved") -> str:
    """Mean ± sample std of a time to solve; with censored runs, '>' marks the mean as a lower bound."""
    values = np.array([r[key] for r in rows], float) / scale
    solved = sum(r[solved_key] for r in rows)
    prefix = "" if solved == len(rows) else ">"
    spread = f" ± {values.std(ddof=1):.0f}{unit}" if len(values) > 1 else ""
    return f"{prefix}{values.mean():.0f}{unit}{spread} ({solved}/{len(rows)} solved)"


def versus(finals: dict, method: str, other: str, resamples: int) -> str:
    """P(method > other) [95% CI] and the exact p on the final returns in finals ({method: array}); '–' where it does not apply."""
    if other not in finals or method == other:
        return "–"
    poi, (low, high) = probability_of_improvement(finals[method], finals[other], resamples)
    return f"{poi:.2f} {fmt_ci(low, high)}, p = {mann_whitney_exact_p(finals[method], finals[other]):.3f}"


def fmt_eval_solve(rows: list) -> str:
    """The student-alone env steps to solve, censored both ways: '>' after the run's steps, an upper bound at the first read-out."""
    return fmt_solve(rows, "eval_steps_to_solve", 1000, "k", "eval_solved") + first_read_out_note(rows)


def first_read_out_note(rows: list) -> str:
    """The student-alone time to solve cannot be read before EVAL_WINDOW evaluations: a run solved there may have solved
    earlier, so its value is an upper bound, said beside the mean."""
    earliest = EVAL_WINDOW * EVAL_INTERVAL
    at_floor = sum(r["eval_solved"] and r["eval_steps_to_solve"] <= earliest for r in rows)
    return f"; {at_floor} at the first possible read-out ({earliest / 1000:.0f}k), an upper bound" if at_floor else ""


def wall_time_line(grid_seconds: float | None, finished: list, args: Args) -> str:
    if grid_seconds is not None:
        return f"- wall time of the runs made by this command: {grid_seconds / 60:.1f} min with {args.workers} workers"
    starts, ends = [], []
    for run in finished:  # each run's summary.json is written as it ends and records its seconds
        path = os.path.join(run.folder(args.runs_dir), SUMMARY_FILE)
        with open(path) as f:
            seconds = json.load(f).get("seconds")
        if seconds is not None:
            ends.append(os.path.getmtime(path))
            starts.append(ends[-1] - seconds)
    if not ends:
        return "- wall time: not measured by this command (report written from finished runs)"
    return (f"- wall time: not measured by this command (report written from finished runs); the runs span "
            f"{(max(ends) - min(starts)) / 60:.1f} min from the first one's start to the last one's end (from their files, "
            "without process start-up)")


def training_metrics(rows: list) -> dict:
    """A method's metrics 1-3 on its runs' training episodes and its mean SPS, as table cells (in the suite table's order)."""
    return dict(env_steps=fmt_solve(rows, "env_steps_to_solve", 1000, "k"), episodes=fmt_solve(rows),
                final=fmt_mean_std([r["final_100_return"] for r in rows]), stability=fmt_mean_std([r["stability"] for r in rows]),
                sps=f"{np.mean([r['sps'] for r in rows if r['sps']]):.0f}")


def per_seed_solve(rows: list, key: str = "episodes_to_solve", scale: float = 1.0, unit: str = "", solved_key: str = "solved") -> str:
    return ", ".join(("" if r[solved_key] else ">") + f"{r[key] / scale:.0f}{unit}" for r in rows)


def plot_band(ax, x, curves: list, method: str, label: str | None = None):
    """Mean ± sample std over seeds of curves sampled at x (labelled as the method, or label)."""
    stacked = np.stack(curves)
    mean, std = stacked.mean(0), (stacked.std(0, ddof=1) if len(stacked) > 1 else np.zeros(stacked.shape[1]))
    color = COLORS.get(method)  # a method without a colour of its own gets matplotlib's next one
    line, = ax.plot(x, mean, color=color, label=label or METHODS[method].label)
    ax.fill_between(x, mean - std, mean + std, color=line.get_color(), alpha=0.2)


def pyplot():
    """matplotlib.pyplot on the file-only Agg backend (no display needed), imported only when a figure is drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def by_step_curve(episodes: dict, args: Args, grid: np.ndarray, ma: np.ndarray) -> np.ndarray:
    """A run's moving average ma (ma[k] ends at episode k + window) sampled at the env steps of grid (NaN before it starts)."""
    return np.interp(grid, episodes["global_step"][args.window - 1:], ma, left=np.nan)


def plot_student_alone_band(ax, method_runs: list, method: str, args: Args, label: str | None = None):
    """Mean ± sample std over the runs of their student-only evaluation returns, by env steps."""
    curves = [c for c in (read_evaluations(run.folder(args.runs_dir)) for run in method_runs) if c]
    if curves and len({tuple(c) for c in curves}) == 1:  # the same evaluation steps in every run
        plot_band(ax, np.array(sorted(curves[0])), [np.array([c[s].mean() for s in sorted(c)]) for c in curves], method, label)


def plot_curves(methods: list, runs: list, args: Args, path: str):
    plt = pyplot()
    fig, (by_episode, by_step) = plt.subplots(1, 2, figsize=(13, 4.8))
    grid = np.linspace(0, args.total_timesteps, 200)
    for method in methods:
        by_episode_curves, by_step_curves = [], []
        for run in (r for r in runs if r.method == method):
            episodes = read_episodes(run.folder(args.runs_dir))
            ma = moving_average(episodes["return"], args.window)  # ma[k] ends at episode k + window
            by_episode_curves.append(ma)
            if len(ma):
                by_step_curves.append(by_step_curve(episodes, args, grid, ma))
        n = min((len(c) for c in by_episode_curves), default=0)  # by episode: up to the shortest run
        if n:
            plot_band(by_episode, np.arange(n) + args.window, [c[:n] for c in by_episode_curves], method)
        if by_step_curves:
            plot_band(by_step, grid, by_step_curves, method)
    for ax, xlabel in ((by_episode, "episode"), (by_step, "environment steps (student)")):
        ax.axhline(args.threshold, color="teal", linestyle="--", label=f"solved ({args.threshold:g})")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(f"raw return, {args.window}-episode moving average")
        ax.grid(alpha=0.3)
    by_episode.set_title(f"LunarLander-v3: mean ± std over {len(args.seeds)} seeds")
    by_step.set_title(f"by environment steps ({args.total_timesteps:,} per run)")
    by_episode.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_student_alone(methods: list, runs: list, args: Args, path: str):
    """Mean ± sample std over seeds of the student-only evaluation return, by env steps."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.8))
    for method in methods:
        plot_student_alone_band(ax, [run for run in runs if run.method == method], method, args)
    ax.axhline(args.threshold, color="teal", linestyle="--", label=f"solved ({args.threshold:g})")
    ax.set_xlabel("environment steps (student's training)")
    ax.set_ylabel(f"raw return of the student alone ({EVAL_EPISODES} episodes an evaluation)")
    ax.set_title(f"Student alone: mean ± sample std over {len(args.seeds)} seeds")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def student_alone_section(methods: list, by_method: dict, finished: list, args: Args) -> list:
    """The ranking: every method on the returns of the student acting alone, best final return first."""
    evaluated = [m for m in methods if np.isfinite([r["eval_final_return"] for r in by_method[m]]).all()]
    if not evaluated:
        return []
    finals = {m: np.array([r["eval_final_return"] for r in by_method[m]]) for m in evaluated}
    lines = ["", "## The student alone: the ranking", "",
             f"Every PPO script evaluates the student acting alone: {EVAL_EPISODES} episodes every {EVAL_INTERVAL:,} env steps "
             f"and at the end, env seeds {PERIODIC_EVAL_SEED_OFFSET:,} + i (disjoint from training's), sampling its policy as in training. These "
             "returns compare like with like: a JSRL training episode is partly the teacher's. Final return: the mean of the "
             f"last {EVAL_WINDOW} evaluations ({EVAL_WINDOW * EVAL_EPISODES} episodes). Env steps to solve: the first "
             f"evaluation at which the mean of the last {EVAL_WINDOW} evaluations reaches {args.threshold:g}, censored (`>`) at "
             "the run's steps. Evaluation steps are not training samples; the last column counts them.", "",
             "| rank | method | final return, student alone | env steps to solve, student alone | IQM [95% CI] "
             "| P(> PPO) [95% CI], exact p | P(> PRM) [95% CI], exact p | per seed | evaluation env steps a run |",
             "|---|---|---|---|---|---|---|---|---|"]
    for rank, m in enumerate(sorted(evaluated, key=lambda m: -finals[m].mean()), 1):
        rs = by_method[m]
        iqm, (lo, hi) = iqm_with_ci(finals[m], args.bootstrap_resamples)
        lines.append(f"| {rank} | {METHODS[m].label} | {fmt_mean_std(finals[m])} "
                     f"| {fmt_eval_solve(rs)} | {iqm:.1f} {fmt_ci(lo, hi, 1)} "
                     f"| {versus(finals, m, 'ppo', args.bootstrap_resamples)} | {versus(finals, m, 'prm', args.bootstrap_resamples)} | {per_seed(finals[m])} "
                     f"| {np.mean([r['eval_env_steps'] for r in rs]):,.0f} |")
    plot_student_alone(evaluated, finished, args, os.path.join(args.out_dir, "student_alone.png"))
    lines += ["", "![student alone](student_alone.png)"]
    return lines


def write_runs_csv(rows: list, args: Args):
    with open(os.path.join(args.out_dir, "runs.csv"), "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["task", "method"])
        writer.writeheader()
        writer.writerows(rows)


def header_lines(title: str, grid: str, raw_note: str, std_note: str, rows: list, runs: list, finished: list, args: Args,
                 grid_seconds: float | None, made: dict, timed: list | None = None, notes: tuple = ()) -> list:
    """A report's opening: what made it, when, the grid (and notes on it), how long (over the runs in timed, default all
    finished), on what; then every run that is missing and why."""
    lines = [
        f"# {title}",
        "",
        f"- command: `{made['command']}`",
        f"- date: {datetime.date.today().isoformat()}, code version: `{made['code_version']}`",
        f"- grid: {grid}",
        *(f"- {note}" for note in notes),
        wall_time_line(grid_seconds, finished if timed is None else timed, args),
        f"- every return below is the raw environment return{raw_note}",
        f"- ± is the sample standard deviation over seeds (ddof=1){std_note}",
        "- the runs were made by code version(s): " + ", ".join(sorted({f"`{r['code_version']}`" for r in rows})),
        "- on CPU(s): " + ", ".join(sorted({f"{r['cpu']}" for r in rows})) + " (runs are bitwise reproducible on one CPU model, "
        "not across models: float kernels differ)",
    ]
    for run in (r for r in runs if r not in finished):
        log = os.path.join(run.folder(args.runs_dir), "log.txt")
        lines.append(f"- **missing run** {run.name}: " + (f"failed, log `{log}`" if os.path.exists(log) else "not run"))
    return lines


def write_report(runs: list, args: Args, grid_seconds: float | None, made: dict):
    os.makedirs(args.out_dir, exist_ok=True)
    finished = [r for r in runs if is_finished(r, args.runs_dir)]
    teacher_steps, teacher_cost_note = 0, ""
    if any(METHODS[r.method].uses_teacher for r in finished):
        teacher_meta = load_teacher(args.teacher)[1]
        if "cost" in teacher_meta:  # training, validation and test episodes: every env step the teacher took
            teacher_steps = int(teacher_meta["cost"]["env_steps"])
            teacher_cost_note = (f"the teacher's {teacher_steps:,} env steps: {teacher_meta['cost']['train_env_steps']:,} of training, "
                                 f"{teacher_meta['cost']['validation_env_steps']:,} of validation and {teacher_meta['cost']['test_env_steps']:,} of its test")
        else:
            teacher_steps = int(teacher_meta["total_timesteps"])
            teacher_cost_note = (f"the teacher's {teacher_steps:,} training steps only; this teacher file does not record its validation "
                                 "and test steps, so the cost is a lower bound")
    rows = [run_metrics(r, args, teacher_steps) for r in finished]
    write_runs_csv(rows, args)

    methods = [m for m in args.methods if any(r["method"] == m for r in rows)]
    by_method = {m: [r for r in rows if r["method"] == m] for m in methods}
    grid = (f"{len(args.methods)} methods x {len(args.seeds)} seeds ({', '.join(map(str, args.seeds))}), {args.total_timesteps:,} env "
            "steps a run" + (f", alpha = {args.alpha}, teacher `{repo_relative(args.teacher)}`" if teacher_steps else ""))
    lines = header_lines("StepScorer reproduction report", grid, "; shaped returns are never reported as scores", "", rows, runs,
                         finished, args, grid_seconds, made)
    lines += [
        "",
        f"## Tables 1 and 2: ours beside the paper's claims (mean ± sample std over {len(args.seeds)} seeds)",
        "",
        f"Metric 1, episodes to solve: first episode at which the {args.window}-episode moving average of the raw return "
        f"reaches {args.threshold:g}; a run that never does counts as its episode count N and shows as `>N` (so `>` marks "
        f"a mean that is a lower bound). Env steps to solve: the student's env step at that episode's end, censored at the "
        f"run's steps the same way; unlike episodes it does not depend on episode length (regret, a per-step penalty, makes "
        f"episodes shorter). Metric 2: mean raw return over the last {args.window} episodes. Metric 3, "
        f"stability: std of the {args.window}-episode moving average over the second half of the run's episodes.",
        "",
        "| method | env steps to solve | episodes to solve | paper | final avg raw return | paper | stability |",
        "|---|---|---|---|---|---|---|",
    ]
    if any(METHODS[m].teacher_acts for m in methods):
        lines[-2:-2] = ["† the teacher acts in some of this method's training episodes, so their returns are not the student's "
                        "and are no score: rank it by the student-alone table below.", ""]
    for m in methods:
        rs = by_method[m]
        spec = METHODS[m]
        metrics = training_metrics(rs)
        lines.append(f"| {spec.label}{' †' if spec.teacher_acts else ''} | {metrics['env_steps']} | {metrics['episodes']} | {spec.paper_solve or '–'} "
                     f"| {metrics['final']} | {spec.paper_final or '–'} | {metrics['stability']} |")
    lines += ["", "Per seed (" + ", ".join(map(str, args.seeds)) + "):", "", "| method | env steps to solve | episodes to solve |", "|---|---|---|"]
    lines += [f"| {METHODS[m].label} | {per_seed_solve(by_method[m], 'env_steps_to_solve', 1000, 'k')} | {per_seed_solve(by_method[m])} |"
              for m in methods]
    lines += ["", "## Robust statistics (rliable's definitions, computed with scipy)", "",
              "P(method > PPO) is P(X > Y) + P(X = Y)/2 over pairs of runs; its interval is a 95% percentile bootstrap. With 5 runs "
              "a side, an interval marked degenerate has shrunk to a point because every resample orders the runs alike: it says "
              "nothing of uncertainty, so the exact two-sided Mann-Whitney p-value stands beside it (its smallest possible value "
              "for 5 against 5 is 2/252 = 0.008).", "",
              "| method | IQM final avg raw return [95% CI] | P(method > PPO) on final return [95% CI] | Mann-Whitney p (exact) "
              "| per-seed final avg raw return |",
              "|---|---|---|---|---|"]
    for m in methods:
        finals = np.array([r["final_100_return"] for r in by_method[m]])
        iqm, (lo, hi) = iqm_with_ci(finals, args.bootstrap_resamples)
        poi_text, p_text = "–", "–"
        if m != "ppo" and "ppo" in by_method:
            baseline = np.array([r["final_100_return"] for r in by_method["ppo"]])
            poi, (plo, phi) = probability_of_improvement(finals, baseline, args.bootstrap_resamples)
            poi_text, p_text = f"{poi:.2f} {fmt_ci(plo, phi)}", f"{mann_whitney_exact_p(finals, baseline):.3f}"
        lines.append(f"| {METHODS[m].label}{' †' if METHODS[m].teacher_acts else ''} | {iqm:.1f} {fmt_ci(lo, hi, 1)} | {poi_text} | {p_text} "
                     f"| {per_seed(finals)} |")
    lines += student_alone_section(methods, by_method, finished, args)
    lines += ["", "## Sample cost", ""]
    if teacher_cost_note:
        lines += [f"A teacher-using method's cost counts {teacher_cost_note}.", ""]
    lines += ["| method | student env steps a run | including the teacher's | of the student's steps, acted by the teacher | SPS (mean) |",
              "|---|---|---|---|---|"]
    for m in methods:
        rs = by_method[m]
        lines.append(f"| {METHODS[m].label} | {rs[0]['student_env_steps']:,} | {rs[0]['env_steps_with_teacher']:,} "
                     f"| {np.mean([r['guided_share'] for r in rs]):.1%} | {training_metrics(rs)['sps']} |")
    curve_methods = [m for m in ("ppo", "prm") if m in methods]
    if curve_methods:
        plot_curves(curve_methods, finished, args, os.path.join(args.out_dir, "learning_curves.png"))
        title = "Figure 1 (missing from the paper): PPO vs PPO + PRM" if len(curve_methods) == 2 else "Learning curves"
        lines += ["", f"## {title}", "", "![learning curves](learning_curves.png)"]
    if len(methods) > len(curve_methods):
        plot_curves(methods, finished, args, os.path.join(args.out_dir, "learning_curves_all.png"))
        lines += ["", "All methods:", "", "![learning curves, all methods](learning_curves_all.png)"]
    report = os.path.join(args.out_dir, "report.md")
    with open(report, "w") as f:
        f.write("\n".join(lines) + "\n")
    print(f"report written to {report}")
    return rows


def teacher_info(task: Task, args: Args) -> dict:
    """The task's teacher: its file, its own test (raw return over disjoint-seed episodes) and its cost in env steps."""
    path = task_teacher(task, args)
    return describe_teacher(path, load_task_teacher(task, path))


def describe_teacher(path: str, meta: dict) -> dict:
    """A teacher file's test (mean, std, episodes, solved rate), its cost in env steps (its training steps, marked a bound,
    where the file records no cost) and the command that made it."""
    evaluation = meta.get("evaluation", {})
    cost = meta.get("cost", {}).get("env_steps")
    return dict(path=repo_relative(path), env_id=meta["env_id"], mean=evaluation.get("mean_return", float("nan")),
                std=evaluation.get("std_return", float("nan")), episodes=evaluation.get("episodes", 0),
                solved_rate=evaluation.get("solved_rate"), cost=int(cost if cost is not None else meta["total_timesteps"]),
                cost_is_bound=cost is None, command=meta.get("command", "unknown"))


def method_label(method: str, task: Task) -> str:
    """A method's name in a task's tables and figures: with a critic teacher, the max over actions is Q(s, mu(s))."""
    return CONTINUOUS_LABELS.get(method, METHODS[method].label) if task.continuous else METHODS[method].label


def fmt_rate(rate: float | None) -> str:
    return "–" if rate is None else f"{rate:.2f}"


def plot_suite(tasks: list, methods: list, runs: list, args: Args, teachers: dict, path: str):
    """One column per task: the student alone (top) and the training episodes' raw return (bottom), by env steps."""
    plt = pyplot()
    fig, axes = plt.subplots(2, len(tasks), figsize=(5.2 * len(tasks), 8.4), squeeze=False)
    grid = np.linspace(0, args.total_timesteps, 200)
    for column, task in enumerate(tasks):
        alone, training = axes[0, column], axes[1, column]
        for method in methods:
            task_runs = [r for r in runs if r.method == method and r.task == task]
            plot_student_alone_band(alone, task_runs, method, args, method_label(method, task))
            by_step = []
            for run in task_runs:
                episodes = read_episodes(run.folder(args.runs_dir))
                ma = moving_average(episodes["return"], args.window)
                if len(ma):
                    by_step.append(by_step_curve(episodes, args, grid, ma))
            if by_step:
                plot_band(training, grid, by_step, method, method_label(method, task))
        threshold = task_threshold(task, args)
        for ax in (alone, training):
            ax.axhline(threshold, color="teal", linestyle="--", label=f"solved ({threshold:g})")
            if task.name in teachers:
                ax.axhline(teachers[task.name]["mean"], color="black", linestyle=":", label="teacher's test return")
            ax.set_xlabel("environment steps (student's training)")
            ax.set_xlim(0, args.total_timesteps * 1.02)
            ax.xaxis.set_major_formatter(lambda x, _: f"{x / 1000:.0f}k")
            ax.grid(alpha=0.3)
        alone.set_title(f"{task.name}: the student alone")
        alone.set_ylabel(f"raw return ({EVAL_EPISODES}-episode evaluations)")
        training.set_title(f"{task.name}: training episodes")
        training.set_ylabel(f"raw return, {args.window}-episode moving average")
    axes[0, 0].legend(loc="best", fontsize=7)
    fig.suptitle(f"mean ± sample std over {len(args.seeds)} seeds" + (" (JSRL's training episodes are partly the teacher's)"
                                                                     if "jsrl" in methods else ""), fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_suite_report(runs: list, args: Args, grid_seconds: float | None, made: dict):
    """The report of a multi-task suite: per task, every method ranked on the student alone, beside the teacher."""
    os.makedirs(args.out_dir, exist_ok=True)
    tasks = list(SUITES[args.suite])
    finished = [r for r in runs if is_finished(r, args.runs_dir)]
    uses_teacher = any(METHODS[m].uses_teacher for m in args.methods)
    teachers = {task.name: teacher_info(task, args) for task in tasks} if uses_teacher else {}
    rows = [run_metrics(r, args, teachers[r.task.name]["cost"] if teachers else 0) for r in finished]
    write_runs_csv(rows, args)
    methods = [m for m in args.methods if any(r["method"] == m for r in rows)]
    grid = (f"{len(tasks)} tasks x {len(args.methods)} methods x {len(args.seeds)} seeds ({', '.join(map(str, args.seeds))}), "
            f"{args.total_timesteps:,} env steps a run for every task and method" + (f", alpha = {args.alpha}" if uses_teacher else ""))
    lines = header_lines(f"StepScorer: the {args.suite} suite", grid, ", whatever reward the learner saw; shaped or delayed rewards "
                         "are never scores", "; `>` marks a time to solve censored at the run's steps (a lower bound)", rows, runs,
                         finished, args, grid_seconds, made)
    lines += ["", "## The tasks and their teachers", "",
              "Each teacher was trained by " + ("`train_teacher_td3.py` (TD3)" if any(t.continuous for t in tasks) else "`train_teacher.py` (DQN)")
              + " and tested greedily on its own disjoint-seed episodes; its solved rate is against the env's reward_threshold (– "
              "where the env has none). "
              "Its cost counts every env step it took: training, validation and test.", "",
              "| task | what it tests | solved at | teacher | teacher's test return | teacher solved rate | teacher's env steps | made by |",
              "|---|---|---|---|---|---|---|---|"]
    for task in tasks:
        t = teachers.get(task.name)
        teacher_cells = (f"`{t['path']}` | {t['mean']:.1f} ± {t['std']:.1f} ({t['episodes']} episodes) | {fmt_rate(t['solved_rate'])} "
                         f"| {'≥' if t['cost_is_bound'] else ''}{t['cost']:,} | `{t['command']}`") if t else "– | – | – | – | –"
        lines.append(f"| {task.name} | {task.why} | {task_threshold(task, args):g} | {teacher_cells} |")
    if any(t.reward_mode == "delayed" for t in tasks) and teachers:
        lines += ["", "A delayed task's teacher is the env's shipped teacher, which learned from the **dense** reward: it tests delayed "
                  "credit with a teacher known to be good, not whether a teacher can be learned from the delayed reward."]
    lines += ["", "## Per task: the student alone, ranked", "",
              f"Final return: the student acting alone, the mean of its last {EVAL_WINDOW} evaluations ({EVAL_WINDOW * EVAL_EPISODES} "
              f"episodes; {EVAL_EPISODES} episodes every {EVAL_INTERVAL:,} env steps, env seeds {PERIODIC_EVAL_SEED_OFFSET:,} + i). Env steps "
              f"to solve: the first evaluation at which the mean of the last {EVAL_WINDOW} evaluations reaches the task's threshold. "
              "IQM and P(> PPO) follow rliable (95% percentile bootstrap; `degenerate` marks an interval shrunk to a point), with the "
              "exact two-sided Mann-Whitney p beside P. Training return: the last 100 training episodes' raw return (JSRL's are "
              "partly acted by its teacher, †). Env steps with the teacher: the student's plus the teacher's cost."]
    for task in tasks:
        by_method = {m: [r for r in rows if r["method"] == m and r["task"] == task.name] for m in methods}
        by_method = {m: rs for m, rs in by_method.items() if rs}
        finals = {m: np.array([r["eval_final_return"] for r in rs]) for m, rs in by_method.items()}
        t = teachers.get(task.name)
        lines += ["", f"### {task.name}", "", f"{task.why}; solved at {task_threshold(task, args):g}" +
                  (f"; the teacher's own test return: {t['mean']:.1f} ± {t['std']:.1f}." if t else "."), "",
                  "| rank | method | final return, student alone | env steps to solve, student alone | IQM [95% CI] "
                  "| P(> PPO) [95% CI], exact p | per seed | training return (last 100) | env steps with the teacher |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for rank, m in enumerate(sorted(by_method, key=lambda m: -np.nanmean(finals[m])), 1):
            rs = by_method[m]
            iqm, (lo, hi) = iqm_with_ci(finals[m], args.bootstrap_resamples)
            lines.append(f"| {rank} | {method_label(m, task)} | {fmt_mean_std(finals[m])} "
                         f"| {fmt_eval_solve(rs)} | {iqm:.1f} {fmt_ci(lo, hi, 1)} "
                         f"| {versus(finals, m, 'ppo', args.bootstrap_resamples)} | {per_seed(finals[m])} "
                         f"| {fmt_mean_std([r['final_100_return'] for r in rs])}{' †' if METHODS[m].teacher_acts else ''} "
                         f"| {rs[0]['env_steps_with_teacher']:,} |")
        lines += ["", f"The main report's metrics 1-3, on the training episodes' raw return ({args.window}-episode moving average "
                  f"reaching {task_threshold(task, args):g}; `>` censored at the run's end), and speed:", "",
                  "| method | env steps to solve | episodes to solve | final avg raw return (last 100) | stability | SPS (mean) |",
                  "|---|---|---|---|---|---|"]
        lines += [f"| {method_label(m, task)}{' †' if METHODS[m].teacher_acts else ''} | " + " | ".join(training_metrics(rs).values()) + " |"
                  for m, rs in by_method.items()]
        if "prm" in finals:
            others = [m for m in finals if m != "prm"]
            lines += ["", "PRM against each, on the student-alone final return: "
                      + "; ".join(f"P(PRM > {method_label(m, task)}) = {versus(finals, 'prm', m, args.bootstrap_resamples)}" for m in others) + "."]
    plot_suite(tasks, methods, finished, args, teachers, os.path.join(args.out_dir, "curves.png"))
    lines += ["", "## Curves", "", "![curves](curves.png)"]
    report = os.path.join(args.out_dir, "report.md")
    with open(report, "w") as f:
        f.write("\n".join(lines) + "\n")
    print(f"report written to {report}")
    return rows


def study_teacher_info(path: str) -> dict:
    """A study teacher: its test and its cost two ways. cost: every env step up to it, as its JSON counts them (for a ladder
    rung, the earlier rungs' tests included); alone: without the other rungs' tests, what making this one teacher took."""
    meta = load_teacher(path)[1]
    cost = meta["cost"]
    return dict(describe_teacher(path, meta), label=teacher_label(path), train_steps=cost["train_env_steps"],
                cost_alone=int(cost["env_steps"] - cost.get("snapshot_test_env_steps", 0)))


def break_even(ppo_curve: list, target: float) -> tuple:
    """(first, settled): the first env step at which PPO alone's mean read-off (over seeds, a list of (step, mean)) reaches
    target, and the step from which it stays at or above it to the curve's end; each None if there is none."""
    first = next((step for step, mean in ppo_curve if mean >= target), None)
    below = [k for k, (_, mean) in enumerate(ppo_curve) if not mean >= target]  # NaN (before 3 evaluations) counts as below
    settled = None if below and below[-1] == len(ppo_curve) - 1 else ppo_curve[below[-1] + 1 if below else 0][0]
    return first, settled


def write_teacher_report(runs: list, args: Args, grid_seconds: float | None, made: dict):
    """The teacher study: the student alone's final return against the teacher's strength, against the total env steps
    with the teacher's counted (PPO alone read off at the same budget), and against alpha."""
    os.makedirs(args.out_dir, exist_ok=True)
    finished = [r for r in runs if is_finished(r, args.runs_dir)]
    teachers = {t["path"]: t for t in map(study_teacher_info, study_teachers())}
    rows = []
    for run in finished:
        t = teachers.get(run.teacher)
        row = run_metrics(run, args, t["cost"] if t else 0)
        rows.append(dict(row, teacher=t["label"] if t else "", alpha=run.alpha if run.alpha is not None else "",
                         teacher_cost=t["cost"] if t else 0, teacher_cost_alone=t["cost_alone"] if t else 0,
                         total_timesteps=run.total_timesteps))
    write_runs_csv(rows, args)
    student = [r for r in rows if r["total_timesteps"] == args.total_timesteps]
    student_steps = max((r["student_env_steps"] for r in student), default=args.total_timesteps)

    def finals(method, teacher=None, alpha=None):
        cell = [r for r in student if r["method"] == method and r["teacher"] == (teacher or "")
                and (alpha is None or r["alpha"] in ("", alpha))]
        return np.array([r["eval_final_return"] for r in sorted(cell, key=lambda r: r["seed"])])

    long_runs = sorted((r for r in finished if r.total_timesteps == args.matched_budget_steps), key=lambda r: r.seed)
    long_evals = [read_evaluations(r.folder(args.runs_dir)) for r in long_runs]

    def ppo_at(budget):
        read = [return_at_budget(e, budget) for e in long_evals]
        return np.array([v for v, _ in read]), any(c for _, c in read)

    ppo_curve = [(step, ppo_at(step)[0].mean()) for step in sorted(long_evals[0])] if long_evals else []
    users = [m for m in args.methods if METHODS[m].uses_teacher]
    ordered = sorted(teachers.values(), key=lambda t: t["mean"])
    ppo200 = finals("ppo")
    grid = (f"LunarLander-v3; {len(teachers)} teachers x {', '.join(users)} at alpha {args.alpha:g}; PRM's alpha in "
            f"{', '.join(f'{a:g}' for a in ALPHAS)} (shipped teacher) and {', '.join(f'{a:g}' for a in WEAK_ALPHAS)} "
            f"(rung step{WEAK_RUNG}); PPO alone for {args.total_timesteps:,} and {args.matched_budget_steps:,} env steps; "
            f"seeds {', '.join(map(str, args.seeds))}")
    lines = header_lines("StepScorer: is PRM worth its teacher?", grid, " of the student acting alone (10-episode evaluations); shaped "
                         "rewards are never scores", "; P is P(X > Y) over runs and p the exact two-sided Mann-Whitney p (5 against 5: "
                         "at least 0.008)", rows, runs, finished, args, grid_seconds, made,
                         timed=[r for r in finished if r.name.startswith("teacher_study/")],
                         notes=(f"its {sum(r.name.startswith('teacher_study/') for r in runs)} own runs are under `teacher_study/`; the "
                                f"other {sum(not r.name.startswith('teacher_study/') for r in runs)} cells are the paper grid's runs (PPO, "
                                "and the shipped teacher at alpha 1), reused as they are",))
    lines += ["", "## The teachers", "",
              "Rungs of one DQN run (`teachers/ladder/`, each the online network at that step, tested on 100 disjoint-seed episodes) "
              "and the shipped teacher (a separate 500k run, its best validated network). **Cost** counts every env step up to the "
              "teacher, as its JSON does: training, validation, and every test so far, the earlier rungs' tests included. **Made "
              "alone** leaves out the other rungs' tests: what a run making only this teacher would have spent.", "",
              "| teacher | file | training steps | test return (100 episodes) | solved rate | cost, env steps | made alone |",
              "|---|---|---|---|---|---|---|"]
    lines += [f"| {t['label']} | `{t['path']}` | {t['train_steps']:,} | {t['mean']:.1f} ± {t['std']:.1f} | {t['solved_rate']:.2f} "
              f"| {t['cost']:,} | {t['cost_alone']:,} |" for t in ordered]
    # 1. strength
    lines += ["", "## 1. The student's final return against the teacher's strength", "",
              f"Final return: the student alone, the mean of its last {EVAL_WINDOW} evaluations ({EVAL_WINDOW * EVAL_EPISODES} episodes) "
              f"after {student_steps:,} env steps. PPO alone at the same steps: {fmt_mean_std(ppo200)} ({per_seed(ppo200)}).", "",
              "| teacher (test return) | " + " | ".join(METHODS[m].label for m in users) + " |", "|---|" + "---|" * len(users)]
    for t in ordered:
        cells = []
        for m in users:
            f = finals(m, t["label"], args.alpha)
            cells.append(f"{fmt_mean_std(f)}; P(> PPO) = {versus({m: f, 'ppo': ppo200}, m, 'ppo', args.bootstrap_resamples)}" if len(f) else "–")
        lines.append(f"| {t['label']} ({t['mean']:.1f}) | " + " | ".join(cells) + " |")
    lines += ["", "Per seed:", "", "| teacher | " + " | ".join(METHODS[m].label for m in users) + " |", "|---|" + "---|" * len(users)]
    lines += [f"| {t['label']} | " + " | ".join(per_seed(finals(m, t["label"], args.alpha)) for m in users) + " |" for t in ordered]
    lines += ["", "![final return against the teacher's test return](strength.png)"]
    # 2. budget
    lines += ["", "## 2. Matched budget: the same env steps spent on PPO alone", "",
              f"Budget: the student's {student_steps:,} env steps plus the teacher's cost. PPO alone at that budget: its return as it stood "
              f"there (the mean of its last {EVAL_WINDOW} evaluations made by then), over the {len(long_runs)} seeds of its "
              f"{args.matched_budget_steps:,}-step runs. `≥` marks a budget past those runs' end: PPO alone is read at its end, with "
              "fewer env steps than the method used, so the comparison favours the method.", ""]
    header = "| teacher | method | final return | budget (cost) | PPO alone at it | P(method > PPO at budget), exact p | budget (made alone) | PPO alone at it | P, p |"
    lines += [header, "|---|---|---|---|---|---|---|---|---|"]
    budget_rows = []
    for t in ordered:
        for m in users:
            f = finals(m, t["label"], args.alpha)
            if not len(f) or not long_evals:
                continue
            cells = []
            for cost in (t["cost"], t["cost_alone"]):
                budget = student_steps + cost
                ppo, censored = ppo_at(budget)
                cells += [f"{'≥' if censored else ''}{budget:,}", fmt_mean_std(ppo), versus({m: f, "ppo": ppo}, m, "ppo", args.bootstrap_resamples)]
            budget_rows.append(dict(teacher=t["label"], method=m, budget=student_steps + t["cost"], final=f.mean()))  # for the figure
            lines.append(f"| {t['label']} | {METHODS[m].label} | {fmt_mean_std(f)} | " + " | ".join(cells) + " |")
    if ppo_curve:
        lines += ["", "Break-even, in means over seeds: PPO alone's mean return (the matched-budget read-off at every evaluation) "
                  "first reaches each cell's mean final return at the first step below, and stays at or above it from the second "
                  "on. Minus the student's steps, these bound the teacher's cost: a teacher cheaper than the first leaves the "
                  "method ahead in mean at its budget, one dearer than the second leaves PPO alone ahead; in between PPO's noisy "
                  "curve crosses the value more than once. The P and p above, not these means, say what is significant.", "",
                  "| teacher | method | final return (mean) | PPO alone first reaches it at | and stays from | teacher cheaper than this: the method ahead "
                  "| dearer than this: PPO ahead | teacher's cost (made alone) |",
                  "|---|---|---|---|---|---|---|---|"]
        for t in ordered:
            for m in users:
                f = finals(m, t["label"], args.alpha)
                if not len(f):
                    continue
                first, settled = break_even(ppo_curve, f.mean())
                end = ppo_curve[-1][0]

                def cost_cell(step):  # a break-even step as a teacher cost
                    if step is None:
                        return f"> {end - student_steps:,} (PPO alone never there in its {end:,} steps)"
                    return "none: PPO alone is there within the student's own steps" if step <= student_steps else f"{step - student_steps:,}"

                lines.append(f"| {t['label']} | {METHODS[m].label} | {f.mean():.1f} | {'never' if first is None else f'{first:,}'} "
                             f"| {'never' if settled is None else f'{settled:,}'} | {cost_cell(first)} | {cost_cell(settled)} "
                             f"| {t['cost']:,} ({t['cost_alone']:,}) |")
    lines += ["", "![return against total env steps, the teacher's included](budget.png)"]
    # 3. alpha
    sweeps = [(teachers[repo_relative(default_teacher("LunarLander-v3"))], ALPHAS), (teachers[repo_relative(ladder_teacher(WEAK_RUNG))], WEAK_ALPHAS)]
    lines += ["", "## 3. PRM's alpha", "", "PRM (regret) with the reward r - alpha * regret; every other flag as the paper's. PPO alone "
              f"(alpha 0, in effect): {fmt_mean_std(ppo200)}.", "", "| teacher | alpha | final return | P(> PPO), exact p | per seed |", "|---|---|---|---|---|"]
    for t, alphas in sweeps:
        for a in alphas:
            f = finals("prm", t["label"], a)
            if len(f):
                lines.append(f"| {t['label']} ({t['mean']:.1f}) | {a:g} | {fmt_mean_std(f)} | {versus({'prm': f, 'ppo': ppo200}, 'prm', 'ppo', args.bootstrap_resamples)} "
                             f"| {per_seed(f)} |")
    lines += ["", "![final return against alpha](alpha.png)"]
    plot_teacher_study(ordered, users, finals, ppo200, long_evals, budget_rows, sweeps, args, student_steps)
    report = os.path.join(args.out_dir, "report.md")
    with open(report, "w") as f:
        f.write("\n".join(lines) + "\n")
    print(f"report written to {report}")
    return rows


def plot_teacher_study(ordered, users, finals, ppo200, long_evals, budget_rows, sweeps, args, student_steps):
    plt = pyplot()

    def errorbar(ax, x, values, **kw):
        means = [v.mean() if len(v) else np.nan for v in values]
        stds = [v.std(ddof=1) if len(v) > 1 else 0.0 for v in values]
        ax.errorbar(x, means, yerr=stds, capsize=3, marker="o", **kw)

    def ppo_band(ax, label):
        if len(ppo200):
            std = ppo200.std(ddof=1) if len(ppo200) > 1 else 0.0
            ax.axhspan(ppo200.mean() - std, ppo200.mean() + std, color=COLORS["ppo"], alpha=0.15)
            ax.axhline(ppo200.mean(), color=COLORS["ppo"], label=label)

    def finish(fig, ax, name):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(os.path.join(args.out_dir, name), dpi=100)
        plt.close(fig)

    # strength
    fig, ax = plt.subplots(figsize=(7, 4.8))
    for m in users:
        errorbar(ax, [t["mean"] for t in ordered], [finals(m, t["label"], args.alpha) for t in ordered], color=COLORS.get(m), label=METHODS[m].label)
    ppo_band(ax, f"PPO alone, {student_steps // 1000}k steps")
    for t in ordered:
        ax.annotate(t["label"], (t["mean"], ax.get_ylim()[0]), fontsize=7, rotation=90, va="bottom")
    ax.set_xlabel("teacher's test return (100 episodes)")
    ax.set_ylabel("student-alone final return")
    ax.set_title(f"final return after {student_steps // 1000}k student steps, mean ± sample std over seeds", fontsize=9)
    finish(fig, ax, "strength.png")
    # budget
    fig, ax = plt.subplots(figsize=(8, 4.8))
    if long_evals:
        steps = np.array(sorted(long_evals[0]))
        curves = [np.array([return_at_budget(e, s)[0] for s in steps]) for e in long_evals]
        keep = np.isfinite(curves[0])
        plot_band(ax, steps[keep], [c[keep] for c in curves], "ppo")
    for m in users:
        points = [r for r in budget_rows if r["method"] == m]
        if points:
            values = [finals(m, r["teacher"], args.alpha) for r in points]
            errorbar(ax, [r["budget"] for r in points], values, color=COLORS.get(m), linestyle="none", label=f"{METHODS[m].label} (teacher's cost + {student_steps // 1000}k)")
            if m == "prm":
                for r in points:
                    ax.annotate(r["teacher"], (r["budget"], r["final"]), fontsize=7, xytext=(4, 4), textcoords="offset points")
    ax.set_xlabel("total env steps: the student's, plus the teacher's cost (its JSON's)")
    ax.set_ylabel("student-alone return")
    ax.xaxis.set_major_formatter(lambda x, _: f"{x / 1000:.0f}k")
    ax.set_title(f"PPO alone (mean of its last {EVAL_WINDOW} evaluations, ± sample std) against the methods at their budgets", fontsize=9)
    finish(fig, ax, "budget.png")
    # alpha
    fig, ax = plt.subplots(figsize=(7, 4.8))
    for (t, alphas), color in zip(sweeps, ("tab:orange", "tab:olive")):
        errorbar(ax, list(alphas), [finals("prm", t["label"], a) for a in alphas], color=color, label=f"PRM, teacher {t['label']} ({t['mean']:.0f})")
    ppo_band(ax, f"PPO alone, {student_steps // 1000}k steps")
    ax.set_xscale("log")
    ax.set_xlabel("alpha (reward r - alpha * regret)")
    ax.set_ylabel("student-alone final return")
    ax.set_title("PRM's sensitivity to alpha, mean ± sample std over seeds", fontsize=9)
    finish(fig, ax, "alpha.png")


def check_args(args: Args):
    if args.teacher is not None and args.suite != "paper":
        raise UserError(f"--teacher is for the paper suite; the {args.suite} suite takes each task's teachers/{{env_id}}.pt")
    resolve_suite(args)
    unknown = [m for m in args.methods if m not in METHODS]
    if unknown:
        raise UserError(f"unknown method {unknown[0]!r}; choose from {', '.join(METHODS)}")
    check_flags(args, positive=("workers", "total_timesteps", "window", "bootstrap_resamples", "matched_budget_steps"))
    if not args.seeds or len(set(args.seeds)) != len(args.seeds):
        raise UserError(f"--seeds must be distinct and not empty, not {args.seeds}")
    if args.suite == "teacher" and any(METHODS[m].uses_teacher for m in args.methods):
        for path in study_teachers():
            load_teacher(path)  # the ladder's files: a missing one is refused now, not dozens of runs later
    for task in SUITES[args.suite]:
        task_threshold(task, args)
        missing = [m for m in args.methods if task.continuous and m not in CONTINUOUS_METHODS]
        if missing:
            raise UserError(f"{missing[0]} has no continuous-action script for {task.env_id}; the {args.suite} suite runs "
                            f"{', '.join(CONTINUOUS_METHODS)}")
        if any(METHODS[m].uses_teacher for m in args.methods):
            path = task_teacher(task, args)
            teacher_env = load_task_teacher(task, path)["env_id"]  # refuse a missing or bad teacher before starting dozens of runs
            if teacher_env != task.env_id:
                raise UserError(f"{path} is a teacher for {teacher_env}, not for {task.env_id}")


def main(args: Args):
    made_by = provenance()  # read now: later edits to the work tree must not change what made this report
    resolve_suite(args)
    writable_dir(args.out_dir, "--out-dir")  # before the grid, not after it
    lock = GridLock(writable_dir(args.runs_dir, "--runs-dir"))
    try:
        runs = plan_runs(args)
        grid_seconds, failed = (None, []) if args.report_only else run_grid(runs, args, made_by["code_version"])
        rows = {"paper": write_report, "teacher": write_teacher_report}.get(args.suite, write_suite_report)(runs, args, grid_seconds, made_by)
    finally:
        lock.release()
    if failed:
        raise RunError(f"{len(failed)} of {len(runs)} runs failed ({', '.join(name for name, _ in failed[:3])}"
                       f"{', ...' if len(failed) > 3 else ''}); the report lists them, their logs say why")
    return rows


if __name__ == "__main__":
    run_command(main, parse_args(Args), check_args, "stopped; finished runs are kept and will not be rerun")
