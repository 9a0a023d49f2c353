"""Does TD3 learn as well in bf16 as in fp32? train_teacher_td3.py at both --precision values on the same rl-zoo preset and
seeds, each seed its own process (run by experiments.launch, so a stopped check resumes where it stopped), then the teachers'
test returns side by side: mean ± sample std over the seeds, P(bf16 > fp32) with a bootstrap interval and the exact
Mann-Whitney p. The finished runs' records go into an archive beside the table ({out}_runs.tar.xz), also when the check is
stopped, so a check longer than one session resumes on a fresh clone: commit the archive, rerun the same command.

    python benchmarks/precision.py                                             # Pendulum-v1 (its 20k preset), 5 seeds
    python benchmarks/precision.py --env-id LunarLanderContinuous-v3 --seeds 1 2
    python benchmarks/precision.py --env-id LunarLanderContinuous-v3 --seeds 1 2 --only bf16   # on a bf16 machine: its runs only

bf16 runs the networks' matmuls in bfloat16 (torch.autocast; weights and Adam state stay fp32). Where the CPU has no bf16 units
it is emulated, several times slower than fp32: that changes its cost, which the table gives, not what it computes.
"""

import hashlib
import json
import os
import shlex
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import train_teacher_td3  # noqa: E402
from common.cli import UserError, parse_args, raise_if_stopped, run_command, stop_requested, warn  # noqa: E402
from common.env import SameStepEnvs  # noqa: E402
from common.metrics import SUMMARY_FILE  # noqa: E402
from common.outputs import claim, command_line, regenerates, write_file, write_json  # noqa: E402
from experiments import store  # noqa: E402
from experiments.stats import mann_whitney_p, probability_of_improvement, smallest_p  # noqa: E402
from experiments.tables import fmt_ci, fmt_mean_std, fmt_p, per_seed, table, verdict  # noqa: E402

PRECISIONS = ("fp32", "bf16")
# flags this benchmark sets for every run (a --train-flags one would relabel or misplace the runs)
RESERVED = ("--precision", "--env-id", "--seed", "--seeds", "--runs-dir", "--run-name", "--save-path", "--evaluate", "--import-sb3",
            "--overwrite")


@dataclass
class Args:
    env_id: str = "Pendulum-v1"
    """the task; train_teacher_td3.py's preset for it (rl-zoo's) sets the budget"""
    seeds: list[int] = field(default_factory=lambda: [1, 2, 3, 4, 5])
    """one teacher a seed and precision, each its own process"""
    workers: int = 2
    """processes at a time"""
    train_flags: str = ""
    """more flags for every run of train_teacher_td3.py, e.g. a shorter --total-timesteps for a trial (then not its preset's)"""
    runs_dir: str = "runs/precision"
    """where the runs go, {runs_dir}/{env_id}/{precision}/; a finished run of the same command is not rerun"""
    out: str | None = None
    """the table (markdown; a JSON of its values beside it); default results/precision_{env_id}.md"""
    bootstrap_resamples: int = 10_000
    """resamples of P(bf16 > fp32)'s interval"""
    overwrite: bool = False
    """replace an existing --out that another command made, and its runs' archive (another check's runs are dropped from it)"""
    only: Literal["fp32", "bf16"] | None = None
    """train this precision's runs only, archived as usual, and write no table: a check split across machines (bf16's runs where
    the CPU has bf16 units, emulated elsewhere at several times the cost); the same command without it then tables them all"""


def train_command(args: Args, precision: str) -> str:
    return f"python train_teacher_td3.py --env-id {args.env_id} --precision {precision} {args.train_flags}".strip()


def run_commands(args: Args) -> dict:
    """{archive name of a run: its command as experiments.launch records it in the run's command.txt}."""
    return {f"{p}/train_teacher_td3__seed{seed}": " ".join([*shlex.split(train_command(args, p))[1:], "--seed", str(seed)])
            for p in PRECISIONS for seed in args.seeds}


def finished(args: Args, name: str) -> bool:
    return store.holds_run(os.path.join(args.runs_dir, args.task_dir, name), args.run_commands[name])


def restore(args: Args):
    """The archive's runs into the runs folder, over the folder a stopped run left too (the launcher would empty it and train the
    run again, and the archive rewritten then would lose its finished copy)."""
    restored = store.restore_runs(args.archive, os.path.join(args.runs_dir, args.task_dir), args.run_commands, over_unfinished=True)
    if restored:
        print(f"{len(restored)} finished runs restored from {os.path.relpath(args.archive, ROOT)}", flush=True)


def archive_finished(args: Args, archived: list | None = None) -> list:
    """The finished runs' kept files into the archive (one made by this command's runs only; check_args refused any other),
    unless they are the archived ones already; the finished runs."""
    done = [name for name in args.run_commands if finished(args, name)]
    if done and done != archived:
        store.write_archive(args.archive, os.path.join(args.runs_dir, args.task_dir), done, replace=True)
    return done


def launch(args: Args, precision: str) -> str:
    """Every seed's run at this precision (finished ones skipped); their folder."""
    runs_dir = os.path.join(args.runs_dir, args.task_dir, precision)
    command = ["-m", "experiments.launch", "--command", train_command(args, precision), "--seeds", *map(str, args.seeds),
               "--workers", str(args.workers), "--runs-dir", runs_dir]
    process, archived = subprocess.Popen([sys.executable, *command], cwd=ROOT), None
    while process.poll() is None:
        if stop_requested():  # a stop asked of this process alone (a scheduler's SIGTERM) reaches the launcher too
            process.send_signal(signal.SIGTERM)
            process.wait()
        archived = archive_finished(args, archived)  # each run kept as soon as it is done: a killed check loses no finished run
        time.sleep(0.5)
    raise_if_stopped()
    archive_finished(args, archived)
    if process.returncode != 0:
        raise UserError(f"a {precision} run failed (its log is in {runs_dir}); rerun this command to retry the unfinished ones")
    return runs_dir


def read_runs(runs_dir: str, seeds: list) -> list:
    """Each seed's summary.json, in the order of seeds (the launcher's folder names)."""
    summaries = []
    for seed in seeds:
        with open(os.path.join(runs_dir, f"train_teacher_td3__seed{seed}", SUMMARY_FILE)) as f:
            summaries.append(json.load(f))
    return summaries


def main(args: Args) -> dict:
    restore(args)
    try:
        runs = {precision: read_runs(launch(args, precision), args.seeds) for precision in ([args.only] if args.only else PRECISIONS)}
    except BaseException:  # a stopped or failed check keeps what finished, and says why it ended
        try:
            archive_finished(args)
        except Exception as e:
            warn(f"the finished runs could not be archived ({e}); they are in {os.path.join(args.runs_dir, args.task_dir)}")
        raise
    if args.only:
        print(f"the {args.only} runs are finished and archived in {os.path.relpath(args.archive, ROOT)}; no table (--only)")
        return {}
    tests = {p: np.array([s["evaluation"]["mean_return"] for s in runs[p]]) for p in PRECISIONS}
    seconds = {p: np.array([s["train_seconds"] for s in runs[p]]) for p in PRECISIONS}
    cpu_seconds = {p: np.array([s.get("cpu_seconds", np.nan) for s in runs[p]]) for p in PRECISIONS}  # runs before 912c943: none
    p_value = mann_whitney_p(tests["bf16"], tests["fp32"])
    prob, (lo, hi) = probability_of_improvement(tests["bf16"], tests["fp32"], args.bootstrap_resamples)
    said = verdict(dict(p_holm=p_value, poi=prob), "bf16", "fp32")  # one comparison: Holm over it is the raw p
    floor = smallest_p(len(args.seeds), len(args.seeds))
    first = runs["fp32"][0]
    versions = sorted({s["code_version"] for p in PRECISIONS for s in runs[p]})  # a check that resumed: several
    cpus = sorted({s["cpu"] for p in PRECISIONS for s in runs[p]})
    lines = [f"# TD3 in bf16 beside fp32 on {args.env_id}", "",
             f"Command: `{args.command}`; code version(s) {', '.join(f'`{v}`' for v in versions)}, on {', '.join(cpus)}; the runs' "
             f"records in `{os.path.relpath(args.archive, ROOT)}`.", "",
             f"`{' '.join(['train_teacher_td3.py', '--env-id', args.env_id, '--precision', 'P', args.train_flags]).strip()}`, "
             f"{first['total_timesteps']:,} env steps{'' if args.train_flags else ' (its preset)'}, seeds "
             f"{', '.join(map(str, args.seeds))}, one process a run. Test return: each teacher's greedy test over its own "
             f"{first['evaluation']['episodes']} held-out episodes (the network its validation chose); ± the sample std over seeds.", "",
             *table(["precision", "test return", "per seed", "training seconds a run (wall)", "CPU-seconds a run (user + system)"],
                    [[p, fmt_mean_std(tests[p]), per_seed(tests[p]), f"{seconds[p].mean():.0f}",
                      f"{cpu_seconds[p].mean():.0f}" if np.isfinite(cpu_seconds[p]).all() else "–"] for p in PRECISIONS]), "",
             f"{said}: P(bf16 > fp32) = {prob:.2f} {fmt_ci(lo, hi)}, exact Mann-Whitney p = {fmt_p(p_value)} ({len(args.seeds)} seeds "
             "a side, the table's one comparison)."
             + (f" With {len(args.seeds)} seeds a side the exact test cannot go below p = {fmt_p(floor)}, so it cannot tell the two "
                "apart at 0.05 whatever they score." if floor >= 0.05 else "")]
    value = dict(command=args.command, env_id=args.env_id, seeds=args.seeds, code_versions=versions, cpus=cpus,
                 test_return={p: tests[p].tolist() for p in PRECISIONS}, train_seconds={p: seconds[p].tolist() for p in PRECISIONS},
                 cpu_seconds={p: [c if np.isfinite(c) else None for c in cpu_seconds[p].tolist()] for p in PRECISIONS},
                 p_bf16_above_fp32=[prob, lo, hi], mann_whitney_p=p_value, verdict=said)
    write_file(args.out, "\n".join(lines) + "\n", args.replace)
    write_json(args.json, value, args.replace, indent=1)
    print("\n".join(lines))
    return value


def check_args(args: Args):
    if len(args.seeds) < 2 or len(set(args.seeds)) != len(args.seeds):
        raise UserError(f"--seeds needs at least two seeds (a sample std and a test), each once, not {args.seeds}")
    if args.workers < 1 or args.bootstrap_resamples < 1:
        raise UserError("--workers and --bootstrap-resamples must be at least 1")
    flags = shlex.split(args.train_flags)
    reserved = [f for f in flags if f.split("=")[0].replace("_", "-") in RESERVED]
    if reserved:
        raise UserError(f"--train-flags may not set {', '.join(reserved)}: this benchmark sets those itself")
    SameStepEnvs(args.env_id, 1, continuous=True).close()  # an unknown or discrete env, or a missing extra
    for precision in PRECISIONS:  # the runs' own flags refused here, in one line, before any run starts
        train_teacher_td3.check_args(train_teacher_td3.parse_with_preset(["--env-id", args.env_id, "--precision", precision, *flags]))
    # a trial's shorter runs go to a folder of their own: the launcher would empty a folder holding another command's runs
    args.task_dir = args.env_id + (f"__{hashlib.sha1(args.train_flags.encode()).hexdigest()[:8]}" if flags else "")
    args.out = args.out or os.path.join("results", f"precision_{args.env_id}.md")
    args.out, args.runs_dir = (p if os.path.isabs(p) else os.path.join(ROOT, p) for p in (args.out, args.runs_dir))
    args.json, args.archive = (os.path.splitext(args.out)[0] + suffix for suffix in (".json", "_runs.tar.xz"))
    args.command = command_line("python benchmarks/precision.py", sys.argv[1:])
    args.replace = args.overwrite or regenerates(args.json, args.command)  # its own table by the same command, else --overwrite
    if not args.only:  # --only writes no table
        claim([args.out, args.json], args.replace)
    args.run_commands = run_commands(args)
    held = store.archive_commands(args.archive) if os.path.exists(args.archive) else {}
    if not args.overwrite and any(args.run_commands.get(name) != command for name, command in held.items()):
        raise UserError(f"{os.path.relpath(args.archive, ROOT)} holds runs of another check (other seeds or flags); give --out "
                        "elsewhere, or --overwrite to replace it with this one's")


if __name__ == "__main__":
    run_command(main, parse_args(Args), check_args)
