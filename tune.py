"""Tune a method's flags with Optuna, as CleanRL's tuner does: a trial runs the method's script once per seed; its value is
the student alone's deterministic final return (the mean of its last 3 evaluations' episodes, eval.csv), averaged over seeds.

The study lives in its storage (sqlite): rerunning a command resumes it, adding trials up to --n-trials in all (a trial cut
short by a stop does not count). The seeds are the pruning steps: after each seed the running mean is reported, and Optuna's
MedianPruner ends a trial below the median of the finished trials' after as many seeds. Locally --workers trials run at a
time, each run a process of one torch thread; with --ray, on an existing Ray cluster through Ray Tune's OptunaSearch, over
the same space, storage and pruner. Needs `pip install -e .[tune]`.

    python tune.py --method prm --n-trials 30 --seeds 42 100 250 --storage sqlite:///runs/tune/prm.db --workers 2
    python tune.py --method ppo --env-id CartPole-v1 --total-timesteps 50000 --script-flags="--num-envs 4" --out runs/tune/ppo.json
"""

import fcntl
import importlib.util
import json
import os
import shlex
import signal
import time
from dataclasses import dataclass

from common.cli import RunError, UserError, check_flags, parse_args, raise_if_stopped, run_command, stop_requested
from common.outputs import claim, create, open_lock, write_json
from experiments.launch import Job, finish_run, start_job, stop_runs
from experiments.suites import METHODS, ROOT, TUNING_SEEDS, Run, Task, shipped_teacher, tuned_cell
from experiments.suites import TUNING_SPACES as SPACES

try:
    import optuna
    from optuna.trial import TrialState
except ImportError:  # refused in one line by check_args
    optuna = None

SET_BY_TUNE = ("--seed", "--seeds", "--total-timesteps", "--threads", "--env-id", "--runs-dir", "--run-name")
SQLITE = "sqlite:///"


@dataclass
class Args:
    method: str = "prm"
    """the method to tune: ppo, prm, pbrs, kickstart, qdagger, jsrl or hurl (its script and flags as the suites run it, and its
    space, experiments/suites.py TUNING_SPACES)"""
    n_trials: int = 20
    """trials of the study in all: a rerun adds trials until the storage holds this many"""
    seeds: tuple[int, ...] = TUNING_SEEDS
    """seeds of every trial, run one after another in this order: the value averages them, the pruner steps on them (by default
    none of the suites' seeds, so that a tuned config is scored on seeds it was not chosen on)"""
    total_timesteps: int = 200_000
    """the student's environment steps a run"""
    env_id: str = "LunarLander-v3"
    """the task; a teacher-using method reads the teacher teachers/{env_id}.pt, as the suites do"""
    storage: str | None = None
    """where the study is kept, resumable: sqlite:///path/to/file.db (relative to here); default sqlite:///{runs_dir}/tune.db"""
    study_name: str | None = None
    """the study's name in the storage; default {method}__{env_id}__{total_timesteps}"""
    workers: int = 2
    """trials at a time, here or on Ray (a trial runs one process at a time, of one torch thread)"""
    runs_dir: str = "runs/tune"
    """where the run folders go: {runs_dir}/{study name}/trial{number}__seed{seed} (with --ray, {runs_dir}/{study name}/ray)"""
    script_flags: str = ""
    """more flags of the script for every run, after the suites' (so they win), given with "=": --script-flags="--num-steps 256" """
    prune: bool = True
    """end a trial early when its running mean is below the median of the finished trials' after as many seeds"""
    pruner_startup_trials: int = 2
    """finished trials before the pruner ends any trial"""
    sampler_seed: int = 0
    """seed of Optuna's TPE sampler (a resumed study's is this plus its number of trials, so it does not repeat itself)"""
    out: str | None = None
    """also write a JSON summary here: the best trial's flags, value and command, every trial's value and state (an existing
    file only if it is this study's, resumed from its storage; any other is refused before any trial runs, unless --overwrite)"""
    overwrite: bool = False
    """replace an existing --out that is not this study's summary"""
    ray: str | None = None
    """address of an existing Ray cluster to run the trials on through Ray Tune, e.g. 127.0.0.1:6379"""


def study_name(args: Args) -> str:
    return args.study_name or f"{args.method}__{args.env_id}__{args.total_timesteps}"


def check_args(args: Args):
    if args.method not in SPACES:
        raise UserError(f"unknown method {args.method!r}; tune.py searches {', '.join(SPACES)}")
    check_flags(args, positive=("n_trials", "total_timesteps", "workers"), non_negative=("pruner_startup_trials",))
    if not args.seeds or len(set(args.seeds)) != len(args.seeds):
        raise UserError(f"--seeds must be distinct and not empty, not {args.seeds}")
    args.storage = args.storage or SQLITE + os.path.join(args.runs_dir, "tune.db")
    path = args.storage[len(SQLITE):]
    if not args.storage.startswith(SQLITE) or path in ("", ":memory:") or args.storage.endswith("/"):
        raise UserError(f"--storage must be a sqlite file, sqlite:///path/to/file.db, not {args.storage!r}")
    if os.path.isdir(path):
        raise UserError(f"--storage {path} is a folder, not a sqlite file")
    if os.path.isfile(path) and os.path.getsize(path) > 0:
        with open(path, "rb") as f:
            if f.read(16) != b"SQLite format 3\x00":
                raise UserError(f"--storage {path} is not a sqlite database (nothing was written)")
    try:
        args.extra = shlex.split(args.script_flags)
    except ValueError as e:
        raise UserError(f"--script-flags: {e}") from None
    taken = SET_BY_TUNE + tuple(f"--{flag}" for flag in SPACES[args.method])
    for flag in (token.split("=")[0] for token in args.extra):
        if flag.replace("_", "-") in taken:
            raise UserError(f"--script-flags must not give {flag}: tune.py sets it")
    teacher = shipped_teacher(Task(args.env_id))
    if METHODS[args.method].uses_teacher and not os.path.isfile(os.path.join(ROOT, teacher)):
        raise UserError(f"{args.method} needs the teacher {teacher}, which is missing")
    for module in ("optuna",) + (("ray", "ray.tune") if args.ray else ()):
        if importlib.util.find_spec(module) is None:
            raise UserError(f"tune.py{' --ray' if args.ray else ''} needs {module}: pip install -e .[tune] (nothing was run)")
    if args.ray:
        from experiments.ray_backend import probe

        probe(args.ray)
    if args.out is not None:
        claim([path, args.out], replace=True)  # only that they are two files: the summary never replaces the study's storage
        args.replace_out = args.overwrite or own_summary(args)
        claim([args.out], args.replace_out)


def own_summary(args: Args) -> bool:
    """Whether the summary at --out is this study's own: the same study in the same storage, which still holds every trial
    the summary lists, with the same values (a rerun resumes the study and rewrites it). A new study, or another under the
    same name and storage path, must not replace a summary (the committed ones among them)."""
    try:
        with open(args.out) as f:
            summary = json.load(f)
    except (OSError, ValueError):
        return False
    if not (isinstance(summary, dict) and summary.get("study") == study_name(args) and summary.get("storage") == args.storage
            and os.path.isfile(args.storage[len(SQLITE):])):
        return False
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        held = optuna.load_study(study_name=study_name(args), storage=args.storage).trials
    except KeyError:  # no study of that name in the storage
        return False
    listed = summary.get("trials", [])
    return len(held) >= len(listed) and all(t.number == s.get("number") and t.value == s.get("value") for t, s in zip(held, listed))


def distributions(method: str) -> dict:
    d = optuna.distributions
    make = {"log": lambda low, high: d.FloatDistribution(low, high, log=True), "float": d.FloatDistribution, "int": d.IntDistribution}
    return {flag: make[kind](low, high) for flag, (kind, low, high) in SPACES[method].items()}


def trial_command(plan: dict, params: dict, seeds: list) -> list:
    """A trial's run: the method's command as the suites build it (teacher, eval flags, one thread) with the params, then
    --script-flags (of a flag given twice the last wins); several seeds as --seeds."""
    cell = tuned_cell(plan["method"], Task(plan["env_id"]), plan["steps"], params)
    command = cell.command(seeds[0]) + list(plan["extra"])
    i = command.index("--seed")
    return command[:i] + ["--seeds" if len(seeds) > 1 else "--seed", *map(str, seeds)] + command[i + 2:]


def final_return(folder: str) -> float:
    """A run's student-alone final return: the last of experiments.collect.pooled_finals of its deterministic evaluations."""
    from common.evaluate import read_evaluations
    from experiments.collect import pooled_finals

    finals = pooled_finals(read_evaluations(folder, "deterministic"))
    if not finals:
        raise ValueError(f"{folder} has no deterministic evaluation in its eval.csv")
    return finals[-1]


def objective(folders: list) -> float:
    """A trial's value after these seeds' runs: the mean of their final returns."""
    return sum(final_return(folder) for folder in folders) / len(folders)


def lock_storage(path: str):
    """One tune.py at a time on a storage file, so that a trial it holds as running is one a dead tune.py left."""
    file = open_lock(path + ".lock")
    try:
        fcntl.flock(file, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        file.close()
        raise UserError(f"{path} is in use by another tune.py; let it finish, stop it, or use another --storage") from None
    return file


def mark_stopped(study, numbers: list):
    """Trials cut short by a stop: failed in the storage, and listed so that they do not count towards --n-trials."""
    for number in numbers:
        if study.trials[number].state == TrialState.RUNNING:
            study.tell(number, state=TrialState.FAIL)
    if numbers:
        study.set_user_attr("stopped", sorted(set(study.user_attrs.get("stopped", [])) | set(numbers)))


def counted(study) -> list:
    """The trials that count towards --n-trials: finished (complete, pruned or failed), not stopped."""
    stopped = set(study.user_attrs.get("stopped", []))
    return [t for t in study.get_trials(states=(TrialState.COMPLETE, TrialState.PRUNED, TrialState.FAIL)) if t.number not in stopped]


def open_study(args: Args, plan: dict):
    """The study, created or loaded (refused if made with other settings), its leftover running trials marked stopped."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    pruner = optuna.pruners.MedianPruner(n_startup_trials=args.pruner_startup_trials) if args.prune else optuna.pruners.NopPruner()
    study = optuna.create_study(storage=args.storage, study_name=study_name(args), direction="maximize", load_if_exists=True, pruner=pruner)
    made_with = study.user_attrs.get("plan", plan)
    if made_with != plan:
        differ = ", ".join(f"{key} {made_with.get(key)} (now {value})" for key, value in plan.items() if made_with.get(key) != value)
        raise UserError(f"study {study.study_name} in {args.storage} was made with {differ}; give another --study-name")
    study.set_user_attr("plan", plan)
    mark_stopped(study, [t.number for t in study.trials if t.state == TrialState.RUNNING])
    study.sampler = optuna.samplers.TPESampler(seed=(args.sampler_seed + len(study.trials)) % 2**32)  # numpy's seed range
    return study


class LocalTrial:
    """A trial on this machine: its seeds' runs one after another, each a process (experiments.launch.start_job: a session of
    its own, its log in its folder, killed with tune.py)."""

    def __init__(self, trial, plan: dict, trial_dir: str):
        self.trial, self.trial_dir, self.done = trial, trial_dir, []
        self.runs = [Run(plan["method"], seed, f"trial{trial.number:04d}__seed{seed}", trial_command(plan, trial.params, [seed]))
                     for seed in plan["seeds"]]
        self.start()

    def start(self):
        self.proc = start_job(Job([self.runs[len(self.done)]]), self.trial_dir)

    def advance(self, study, prune: bool) -> bool:
        """Its process ended: report the running mean and start the next seed, or end the trial (True): failed, pruned or done."""
        run, number = self.runs[len(self.done)], self.trial.number
        folder = run.folder(self.trial_dir)
        try:
            failure = finish_run(run, self.proc.returncode, self.trial_dir)
            if failure is not None:
                raise ValueError(f"seed {run.seed} failed ({failure}); its log: {os.path.join(folder, 'log.txt')}")
            value = objective(self.done + [folder])
        except (ValueError, KeyError, OSError) as e:  # a failed run, or no evaluation to read
            self.trial.set_user_attr("error", str(e))
            study.tell(self.trial, state=TrialState.FAIL)
            print(f"trial {number} failed: {e}", flush=True)
            return True
        self.done.append(folder)
        self.trial.report(value, len(self.done))
        ended = "finished" if len(self.done) == len(self.runs) else "pruned" if prune and self.trial.should_prune() else None
        if ended is None:
            self.start()
            return False
        if ended == "finished":
            study.tell(self.trial, value)
        else:
            study.tell(self.trial, state=TrialState.PRUNED)
        print(f"trial {number} {ended} after {len(self.done)} seeds: {value:.2f} ({flags_text(self.trial.params)})", flush=True)
        return True


def run_local(study, plan: dict, args: Args, trial_dir: str, todo: int):
    """todo trials, --workers at a time. A stop (Ctrl-C, SIGTERM) stops the running runs within seconds (SIGTERM, SIGKILL 5 s
    later); their trials are marked stopped, finished ones stay in the storage."""
    running, asked = [], 0
    try:
        while asked < todo or running:
            raise_if_stopped()
            while asked < todo and len(running) < args.workers:
                running.append(LocalTrial(study.ask(distributions(args.method)), plan, trial_dir))
                asked += 1
            running = [t for t in running if t.proc.poll() is None or not t.advance(study, args.prune)]
            time.sleep(0.2)
    finally:
        stop_runs([t.proc for t in running], grace=5.0)
        mark_stopped(study, [t.trial.number for t in running])


def ray_trial(config: dict, plan: dict):
    """A Ray Tune trial, on a worker: the seeds' runs one after another in scratch folders; after each, the running mean is
    reported with the seed's run folder as a checkpoint (which Tune keeps under --runs-dir)."""
    import subprocess
    import sys
    import tempfile

    from ray import tune as ray_tune

    from experiments.launch import die_with_parent
    from experiments.suites import ROOT as root  # the repo as shipped to this worker

    done = []
    with tempfile.TemporaryDirectory() as scratch:
        for seed in plan["seeds"]:
            command = [sys.executable, *trial_command(plan, config, [seed]), "--runs-dir", scratch, "--run-name", f"seed{seed}"]
            proc = subprocess.run(command, cwd=root, capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"},
                                  preexec_fn=die_with_parent)
            if proc.returncode != 0:
                raise RuntimeError(f"seed {seed} exited {proc.returncode}: {(proc.stderr or proc.stdout).strip()[-500:]}")
            done.append(os.path.join(scratch, f"seed{seed}"))
            with create(os.path.join(done[-1], "log.txt")) as f:
                f.write(proc.stdout + proc.stderr)
            checkpoint = ray_tune.Checkpoint.from_directory(done[-1])
            ray_tune.report({"objective": objective(done), "seeds_done": len(done)}, checkpoint=checkpoint)


def run_on_ray(study, plan: dict, args: Args, trial_dir: str, todo: int):
    """todo trials on the cluster at --ray through Ray Tune's OptunaSearch, which keeps them in the same storage. Tune asks the
    stopper before it tells the searcher, so the stopper reports each result and asks the pruner; the searcher records the end."""
    import ray
    from ray import tune as ray_tune
    from ray.tune.search.optuna import OptunaSearch

    from experiments.ray_backend import connect

    pruned, stopped, reported, n_seeds = set(), [], {}, len(plan["seeds"])

    class Search(OptunaSearch):
        def on_trial_result(self, trial_id, result):
            pass  # reported by the stopper

        def on_trial_complete(self, trial_id, result=None, error=False):
            if trial_id in pruned:
                self._ot_study.tell(self._ot_trials[trial_id], state=TrialState.PRUNED)
                self._completed_trials.add(trial_id)
                return
            if not error and (result or {}).get("seeds_done") != n_seeds:  # stopped before its last seed
                stopped.append(self._ot_trials[trial_id].number)
                result, error = None, True
            super().on_trial_complete(trial_id, result, error)

    class Stopper(ray_tune.Stopper):
        def __call__(self, trial_id, result):
            trial = search._ot_trials[trial_id]
            if reported.get(trial_id) != result["seeds_done"]:  # Tune repeats a trial's last result at its end
                reported[trial_id] = result["seeds_done"]
                trial.report(result["objective"], result["seeds_done"])
            if args.prune and result["seeds_done"] < n_seeds and trial.should_prune():
                pruned.add(trial_id)
            return trial_id in pruned

        def stop_all(self):
            return stop_requested()

    search = Search(distributions(args.method), metric="objective", mode="max", sampler=study.sampler, study_name=study.study_name,
                    storage=optuna.storages.RDBStorage(args.storage))
    search._ot_study.pruner = study.pruner
    os.environ["TUNE_DISABLE_SIGINT_HANDLER"] = "1"  # a stop is run_command's: the stopper sees it
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    connect(args.ray)
    for sig, handler in handlers.items():  # ray.init's own handlers would end tune.py at once, its trials left running
        signal.signal(sig, handler)
    try:
        trainable = ray_tune.with_resources(ray_tune.with_parameters(ray_trial, plan=plan), {"cpu": 1})
        config = ray_tune.TuneConfig(search_alg=search, num_samples=todo, max_concurrent_trials=args.workers)
        run_config = ray_tune.RunConfig(name="ray", storage_path=os.path.abspath(trial_dir), stop=Stopper(), verbose=0)
        ray_tune.Tuner(trainable, tune_config=config, run_config=run_config).fit()
    finally:
        ray.shutdown()
        stopped += [trial.number for key, trial in search._ot_trials.items() if key not in search._completed_trials]  # a stop's
        mark_stopped(study, stopped)
    raise_if_stopped()


def flags_text(params: dict) -> str:
    return " ".join(f"--{flag} {value:.4g}" if isinstance(value, float) else f"--{flag} {value}" for flag, value in params.items())


def summarize(args: Args, plan: dict) -> dict:
    """Print the best trial and write the summary to --out; RunError if no trial has finished."""
    study = optuna.load_study(study_name=study_name(args), storage=args.storage)
    stopped = set(study.user_attrs.get("stopped", []))
    trials = [dict(number=t.number, state="STOPPED" if t.number in stopped else t.state.name, value=t.value, params=t.params,
                   seeds_done=len(t.intermediate_values), error=t.user_attrs.get("error")) for t in study.trials]
    best = study.best_trial if any(t["state"] == "COMPLETE" for t in trials) else None
    command = None if best is None else " ".join(["python", *trial_command(plan, best.params, plan["seeds"])])
    summary = dict(study=study.study_name, storage=args.storage, plan=plan, trials=trials,
                   best=best and dict(number=best.number, value=best.value, params=best.params, command=command))
    if args.out:
        write_json(args.out, summary, args.replace_out, indent=1)
    counts = {state: sum(t["state"] == state for t in trials) for state in ("COMPLETE", "PRUNED", "FAIL", "STOPPED")}
    print(f"study {study.study_name}: {len(trials)} trials ({', '.join(f'{n} {s.lower()}' for s, n in counts.items() if n)})")
    if best is None:
        error = next((f"; trial {t['number']}: {t['error']}" for t in trials if t["error"]), "")
        raise RunError(f"no trial of the study has finished{error}")
    print(f"best: trial {best.number}, {best.value:.2f} (the student alone's final return, mean over {len(plan['seeds'])} seeds) with "
          f"{flags_text(best.params)}\n  {command}")
    return summary


def main(args: Args) -> dict:
    from common.outputs import writable_dir

    plan = dict(method=args.method, env_id=args.env_id, steps=args.total_timesteps, seeds=list(args.seeds), extra=args.extra,
                space={flag: list(bounds) for flag, bounds in SPACES[args.method].items()})  # a study resumes only over its own space
    path = args.storage[len(SQLITE):]
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    lock = lock_storage(path)
    try:
        study = open_study(args, plan)
        todo = args.n_trials - len(counted(study))
        trial_dir = writable_dir(os.path.join(args.runs_dir, study.study_name), "--runs-dir")
        print(f"study {study.study_name} in {args.storage}: {args.n_trials - todo} of {args.n_trials} trials done; running "
              f"{max(0, todo)} {f'on Ray at {args.ray}' if args.ray else f'{args.workers} at a time'}, runs in {trial_dir}", flush=True)
        if todo > 0:
            (run_on_ray if args.ray else run_local)(study, plan, args, trial_dir, todo)
        return summarize(args, plan)
    finally:
        lock.close()


if __name__ == "__main__":
    run_command(main, parse_args(Args), check_args, "stopped; the finished trials are kept in the storage, a rerun resumes the study")
