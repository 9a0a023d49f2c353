"""Running a grid of commands: resume markers, the runs-folder lock, a local process pool with its stop handling, progress.

Usable on any command, as CleanRL's benchmark.py is:

    python -m experiments.launch --command "python ppo_yours.py --your-flag 1" --seeds 1 2 3 --workers 2 --seeds-per-process 3
"""

import contextlib
import ctypes
import fcntl
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass

from common.cli import GridDrained, UserError, drain_requested, raise_if_stopped, warn
from common.metrics import SUMMARY_FILE
from common.outputs import create, open_lock
from experiments import store
from experiments.suites import ROOT, Run


def is_finished(run: Run, runs_dir: str) -> bool:
    """A run is finished when it wrote its summary and was made by the same command."""
    folder = run.folder(runs_dir)
    return os.path.exists(os.path.join(folder, SUMMARY_FILE)) and store.holds_run(folder, " ".join(run.command))


def mark_finished(run: Run, runs_dir: str):
    """Record the command that made a run that succeeded: what is_finished compares against."""
    with create(os.path.join(run.folder(runs_dir), "command.txt")) as f:
        f.write(" ".join(run.command) + "\n")


def finish_run(run: Run, code: int, runs_dir: str) -> str | None:
    """A run's process ended with exit code: None, the run marked finished, if it succeeded and wrote its summary; else why not."""
    if code != 0:
        return f"exit {code}"
    if not os.path.exists(os.path.join(run.folder(runs_dir), SUMMARY_FILE)):
        return f"exit 0, but it wrote no {SUMMARY_FILE}"
    mark_finished(run, runs_dir)
    return None


def run_code_version(run: Run, runs_dir: str) -> str:
    with open(os.path.join(run.folder(runs_dir), SUMMARY_FILE)) as f:
        return json.load(f).get("code_version", "unknown")


class Job:
    """Runs that one process makes: a run alone, or the runs of a command that differ only in their seed, as one process
    with --seeds (each seed an independent run; see common/seeds.py). Only the PPO scripts take --seeds."""

    def __init__(self, runs: list):
        self.runs = runs

    def command(self) -> list:
        """The job's command, without where its runs go."""
        first = self.runs[0]
        if len(self.runs) == 1:
            return list(first.command)
        i = first.command.index("--seed")
        return first.command[:i] + ["--seeds", *(str(run.seed) for run in self.runs)] + first.command[i + 2:]

    def run_name(self) -> str:
        """The run folder's name, {seed} standing for each seed's (a job of one: the run's own name)."""
        first = self.runs[0]
        return first.name if len(self.runs) == 1 else first.name[: -len(str(first.seed))] + "{seed}"

    def full_command(self, runs_dir: str) -> list:
        return [sys.executable, *self.command(), "--runs-dir", os.path.abspath(runs_dir), "--run-name", self.run_name()]


def packable(run: Run) -> bool:
    """Whether a run can share a process with other seeds: a PPO script (they take --seeds), named ...seed{N}."""
    script = os.path.basename(run.command[0])
    return script.startswith("ppo") and "--seed" in run.command and run.name.endswith(f"seed{run.seed}")


def plan_jobs(runs: list, seeds_per_process: int) -> list:
    """The runs as jobs: the runs of one command that differ only in their seed, seeds_per_process at a time, in order."""
    groups = {}
    for run in runs:
        if packable(run) and seeds_per_process > 1:
            i = run.command.index("--seed")
            key = (tuple(run.command[:i] + run.command[i + 2:]), run.name[: -len(str(run.seed))])
        else:
            key = id(run)
        groups.setdefault(key, []).append(run)
    return [Job(group[k:k + seeds_per_process]) for group in groups.values() for k in range(0, len(group), max(1, seeds_per_process))]


class GridLock:
    """One reproduce.py at a time in a runs folder: an exclusive lock on its .reproduce.lock, which holds the owner's pid.

    Two grids in one folder would run every job twice and read each other's half-written files. The kernel
    drops the lock when its owner dies, even by SIGKILL, so a dead owner's lock is simply taken over.
    """

    def __init__(self, runs_dir: str):
        self.path = os.path.join(runs_dir, ".reproduce.lock")
        self.file = open_lock(self.path)
        try:
            fcntl.flock(self.file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self.file.seek(0)
            owner = self.file.read().strip() or "unknown"
            self.file.close()
            raise UserError(f"{runs_dir} is in use by another reproduce.py (pid {owner}); let it finish, stop it, or use another "
                            "--runs-dir") from None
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


def start_job(job: Job, runs_dir: str) -> subprocess.Popen:
    """The job's process, in its own process group. Its runs' folders are emptied first, so a rerun never mixes with old
    files; its log goes to the first run's folder (and is copied to the others' when it ends)."""
    for run in job.runs:
        shutil.rmtree(run.folder(runs_dir), ignore_errors=True)
        os.makedirs(run.folder(runs_dir))
    with create(os.path.join(job.runs[0].folder(runs_dir), "log.txt")) as log:
        return subprocess.Popen(job.full_command(runs_dir), cwd=ROOT, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                                env={**os.environ, "OMP_NUM_THREADS": "1"}, start_new_session=True, preexec_fn=die_with_parent)


def end_job(job: Job, code: int, runs_dir: str, on_done):
    """A job's process ended: its log in every run's folder, each run marked finished if it succeeded and wrote its summary,
    and reported (on_done(run, why it failed or None, its log))."""
    log = os.path.join(job.runs[0].folder(runs_dir), "log.txt")
    with open(log, "rb") as f:
        text = f.read()
    for run in job.runs:
        if run is not job.runs[0] and os.path.isdir(run.folder(runs_dir)):
            with create(os.path.join(run.folder(runs_dir), "log.txt")) as f:
                f.write(text.decode(errors="replace"))
        on_done(run, finish_run(run, code, runs_dir), os.path.join(run.folder(runs_dir), "log.txt"))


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


def run_processes(jobs: list, args, on_done):
    """Run the jobs as processes, --workers at a time. A stop (Ctrl-C, SIGTERM) starts no more jobs and stops
    the running ones within seconds; finished runs are kept, those that ended while the grid was suspended or during the
    stop's grace too. SIGUSR1 drains the grid: no more jobs start, the running ones finish and are marked, and it ends."""
    queue, running = list(jobs), {}
    try:
        while (queue and not drain_requested()) or running:
            raise_if_stopped()
            while queue and not drain_requested() and len(running) < args.workers:
                job = queue.pop(0)
                running[start_job(job, args.runs_dir)] = job
            for proc in [p for p in running if p.poll() is not None]:
                end_job(running.pop(proc), proc.returncode, args.runs_dir, on_done)
            on_done(None, None, None)
            time.sleep(0.2)
    finally:
        stop_runs(list(running))
        for proc in [p for p in running if p.returncode == 0]:  # it had ended on its own: kept; the stopped ones are not failures
            end_job(running.pop(proc), 0, args.runs_dir, on_done)


def raise_if_drained(runs: list, runs_dir: str):
    """A grid drained before all its runs finished ends with how many it left, and that its own command resumes them."""
    left = sum(not is_finished(run, runs_dir) for run in runs)
    if drain_requested() and left:
        raise GridDrained(f"drained: {left} of {len(runs)} runs not finished; the same command runs them")


class Progress:
    """One line over the whole grid: done, running, failed, elapsed and an estimate of what remains; prefix names the command."""

    def __init__(self, total: int, workers: int, prefix: str):
        self.total, self.workers, self.done, self.failed, self.start = total, workers, 0, [], time.time()
        self.last_print, self.prefix = 0.0, prefix

    def update(self, run=None, failure=None, log_path=None):
        if run is not None:
            self.done += 1
            if failure is not None:
                self.failed.append((run.name, log_path))
                print(f"\nrun {run.name} failed ({failure}); its log: {log_path}", flush=True)
        if run is None and time.time() - self.last_print < 10:
            return
        self.last_print = time.time()
        elapsed = time.time() - self.start
        running = min(self.workers, self.total - self.done)
        remaining = (f"remaining ~{elapsed / self.done * (self.total - self.done) / 60:5.1f} min" if self.done
                     else "remaining: known once a run ends")
        print(f"[{self.prefix}] {self.done}/{self.total} done, {running} running, {len(self.failed)} failed | "
              f"elapsed {elapsed / 60:5.1f} min | {remaining}", flush=True)


def run_grid(runs: list, args, code_version: str, prefix: str = "reproduce") -> tuple:
    """Run the grid's unfinished runs: (their wall time in seconds, None when none was left to run; failed runs)."""
    todo = [run for run in runs if not is_finished(run, args.runs_dir)]
    print(f"{len(runs) - len(todo)} of {len(runs)} runs already finished; running {len(todo)} "
          f"{'on Ray at ' + args.ray if args.ray else f'with {args.workers} workers'}, up to {args.seeds_per_process} seeds a process",
          flush=True)
    older = [run.name for run in runs if run not in todo and run_code_version(run, args.runs_dir) != code_version]
    if older:
        warn(f"{len(older)} finished run(s) ({', '.join(older[:3])}{', ...' if len(older) > 3 else ''}) were made by "
             f"other code versions than this one ({code_version}); they are reused as they are: delete their folders to rerun them")
    if not todo:
        return None, []
    jobs = plan_jobs(todo, args.seeds_per_process)
    progress = Progress(len(todo), args.workers, prefix)
    if args.ray:
        from experiments.ray_backend import run_on_ray  # Ray is imported only when asked for

        run_on_ray(jobs, args, progress.update)
    else:
        run_processes(jobs, args, progress.update)
    return time.time() - progress.start, progress.failed


@dataclass
class Args:
    command: str
    """the command of every run, without its seed, e.g. "python ppo_yours.py --your-flag 1" (it must take --seed, --runs-dir and
    --run-name, as every script here does; a PPO script also takes --seeds, which packs seeds into one process)"""
    seeds: tuple[int, ...] = (42, 100, 250, 500, 1000)
    """seeds to run it with, each its own run folder {script}__seed{N}"""
    workers: int = os.cpu_count() or 1
    """processes at a time on this machine (one torch thread each)"""
    seeds_per_process: int = 1
    """seeds one process trains at once (PPO scripts only); resume is per seed"""
    runs_dir: str = "runs/launch"
    """where the run folders go; a run whose folder holds a finished run of the same command is not rerun"""
    ray: str | None = None
    """address of an existing Ray cluster to run on instead (needs `pip install -e .[ray]`), e.g. 127.0.0.1:6379"""


def check_args(args: Args):
    import shlex

    from common.cli import check_flags

    check_flags(args, positive=("workers", "seeds_per_process"))
    try:
        argv = shlex.split(args.command)
    except ValueError as e:
        raise UserError(f"--command {args.command!r}: {e}") from None
    if argv[:1] == ["python"]:
        argv = argv[1:]
    script = os.path.realpath(os.path.join(ROOT, argv[0])) if argv else ""
    if not os.path.isfile(script) or os.path.commonpath([script, os.path.realpath(ROOT)]) != os.path.realpath(ROOT):
        raise UserError(f"--command must start with a script of this repo (python <script> ...), not {args.command!r}")
    if "--seed" in argv or "--seeds" in argv:
        raise UserError("--command must not give a seed: --seeds gives them")
    if not args.seeds or len(set(args.seeds)) != len(args.seeds):
        raise UserError(f"--seeds must be distinct and not empty, not {args.seeds}")
    args.argv = argv


def main(args: Args):
    """Run --command for every seed (resuming finished runs), then print where each run is."""
    from common.checkpoint import provenance
    from common.cli import RunError
    from common.outputs import writable_dir

    stem = os.path.splitext(os.path.basename(args.argv[0]))[0]
    runs = [Run(stem, seed, f"{stem}__seed{seed}", [*args.argv, "--seed", str(seed)]) for seed in args.seeds]
    lock = GridLock(writable_dir(args.runs_dir, "--runs-dir"))
    try:
        _, failed = run_grid(runs, args, provenance()["code_version"], "launch")
    finally:
        lock.release()
    for run in runs:
        state = ("failed" if any(name == run.name for name, _ in failed) else "finished" if is_finished(run, args.runs_dir)
                 else "not started")
        print(f"{run.folder(args.runs_dir)}: {state}")
    if failed:
        raise RunError(f"{len(failed)} of {len(runs)} runs failed; their logs say why")
    raise_if_drained(runs, args.runs_dir)


if __name__ == "__main__":
    from common.cli import parse_args, run_command

    run_command(main, parse_args(Args), check_args, "stopped; finished runs are kept and will not be rerun")
