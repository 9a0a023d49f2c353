"""The per-run episode file, the run folder and the summary that marks a run finished.

Every finished episode is one row of runs/<run_name>/episodes.csv, flushed at once so a stopped run
keeps what it logged: episode, global_step, return (raw environment return), length, and for PRM
runs shaped_return (what the student was trained on, never a score).
"""

import csv
import glob
import json
import os
import time

import numpy as np

from common.cli import UserError
from common.outputs import create, writable_dir, write_file

EPISODE_FILE = "episodes.csv"
UPDATE_FILE = "updates.csv"
SUMMARY_FILE = "summary.json"
EPISODE_COLUMNS = ["episode", "global_step", "return", "length"]
EVAL_WINDOW = 3  # evaluations the student alone's final return averages: 3 x its episodes distinct start states a mode
TRACK_CONNECT_SECONDS = 20  # wandb.init's wait for a server that took the connection, within the 30 s a stop may take


def holds_a_run(folder: str) -> bool:
    """Whether a folder holds (part of) a run: its episode file, summary or TensorBoard events."""
    return (os.path.exists(os.path.join(folder, EPISODE_FILE)) or os.path.exists(os.path.join(folder, SUMMARY_FILE))
            or bool(glob.glob(os.path.join(folder, "events.out.tfevents.*"))))


def new_run_dir(runs_dir: str, run_name: str | None, default_name: str) -> str:
    """The folder of a new run, made and checked writable now, before the run starts.

    A folder that already holds a run is never written into: a chosen --run-name is refused, and a
    default name that is taken (two runs started in the same second) gets a suffix.
    """
    if os.path.exists(runs_dir) and not os.path.isdir(runs_dir):
        raise UserError(f"--runs-dir {runs_dir} is a file, not a folder")
    folder = os.path.join(runs_dir, run_name or default_name)
    if run_name is not None and holds_a_run(folder):
        raise UserError(f"{folder} already holds a run; choose another --run-name or remove that folder (nothing was overwritten)")
    suffix = 2
    while holds_a_run(folder):
        folder, suffix = os.path.join(runs_dir, f"{default_name}_{suffix}"), suffix + 1
    return writable_dir(folder, "the run folder")


def probe_wandb():
    """UserError in one line, at once, when W&B is online (WANDB_MODE neither offline nor disabled) and nothing answers at
    its server (WANDB_BASE_URL, default https://api.wandb.ai): wandb.init alone would retry for a minute or more."""
    import socket
    from urllib.parse import urlparse

    if os.environ.get("WANDB_MODE", "online") in ("offline", "dryrun", "disabled"):
        return
    url = urlparse(os.environ.get("WANDB_BASE_URL", "https://api.wandb.ai"))
    try:
        socket.create_connection((url.hostname, url.port or (443 if url.scheme == "https" else 80)), timeout=10).close()
    except (OSError, ValueError, TypeError) as e:
        raise UserError(f"--track cannot reach W&B at {url.geturl()}: {getattr(e, 'strerror', None) or e}; WANDB_MODE=offline "
                        "logs without a server") from None


def run_writer(args, run_args: dict, run_dir: str):
    """A run's TensorBoard writer (also W&B's with --track), its flags (run_args) logged as a hyperparameters table."""
    from torch.utils.tensorboard import SummaryWriter  # imported late: it is slow, and bad flags fail first

    writer = SummaryWriter(run_dir)
    if getattr(args, "track", False):
        writer = TrackedWriter(writer, args, run_args, run_dir)
    writer.add_text("hyperparameters", "|param|value|\n|-|-|\n" + "\n".join(f"|{k}|{v}|" for k, v in run_args.items()))
    return writer


class TrackedWriter:
    """A TensorBoard writer that sends every scalar to a Weights & Biases run too (--track): one W&B run a seed, named as
    its run folder, its config the seed's flags; offline when WANDB_MODE=offline."""

    def __init__(self, writer, args, config: dict, run_dir: str):
        import wandb

        self.writer = writer
        probe_wandb()
        try:  # a server that takes the connection but does not answer: refused within TRACK_CONNECT_SECONDS, not retried for minutes
            self.run = wandb.init(project=args.wandb_project_name, entity=args.wandb_entity, name=os.path.basename(run_dir),
                                  config=config, dir=run_dir, reinit="create_new",
                                  settings=wandb.Settings(init_timeout=TRACK_CONNECT_SECONDS))
        except Exception as e:  # noqa: BLE001  wandb raises its own errors, and others from its service process
            first = str(e).strip().splitlines()[0][:160] if str(e).strip() else type(e).__name__
            raise UserError(f"--track could not start a W&B run ({first}); WANDB_MODE=offline logs without a server") from None

    def add_scalar(self, name: str, value, global_step: int):
        self.writer.add_scalar(name, value, global_step)
        self.run.log({name: float(value), "global_step": global_step})

    def add_text(self, name: str, text: str):
        self.writer.add_text(name, text)

    def close(self):
        self.writer.close()
        self.run.finish()


class EpisodeLog:
    """Appends one row per finished episode to the run's episodes.csv (a new file: an old one is never truncated). returns:
    every episode's raw return; own_returns: those of the episodes the student acted alone (all but those a guide began)."""

    def __init__(self, run_dir: str, extra_columns=()):
        os.makedirs(run_dir, exist_ok=True)
        self.columns = EPISODE_COLUMNS + list(extra_columns)
        self.file = create(os.path.join(run_dir, EPISODE_FILE), newline="")
        self.writer = csv.writer(self.file)
        self.writer.writerow(self.columns)
        self.returns, self.own_returns = [], []

    def add(self, global_step: int, raw_return: float, length: int, *extra, own: bool = True):
        self.returns.append(raw_return)
        self.own_returns += [raw_return] if own else []
        self.writer.writerow([len(self.returns), global_step, f"{raw_return:.4f}", length, *(f"{x:.4f}" for x in extra)])
        self.file.flush()

    def recent_mean(self, n: int = 100) -> float:
        """The mean raw return of the last n episodes the student acted alone (nan before any)."""
        return float(np.mean(self.own_returns[-n:])) if self.own_returns else float("nan")

    def close(self):
        self.file.close()


class UpdateLog:
    """Appends the scalars logged once an update (losses, explained variance, a method's diagnostics) to the run's
    updates.csv, one row a scalar (global_step, name, value): what reports quote without reading TensorBoard's files."""

    def __init__(self, run_dir: str):
        self.file = create(os.path.join(run_dir, UPDATE_FILE), newline="")
        self.writer = csv.writer(self.file)
        self.writer.writerow(["global_step", "name", "value"])

    def add(self, global_step: int, scalars: dict):
        self.writer.writerows([global_step, name, f"{float(value):.6g}"] for name, value in scalars.items())
        self.file.flush()

    def close(self):
        self.file.close()


def teacher_progress_line(global_step: int, total: int, start_time: float, episode_log: EpisodeLog, best: dict) -> str:
    """A teacher script's progress: steps, SPS, episodes, the mean raw return of the last 100 and the best validation so far
    ("none yet" before the first of each, not nan and -inf)."""
    recent = f"{episode_log.recent_mean():8.1f}" if episode_log.returns else " none yet"
    validation = f"{best['mean_return']:7.1f} at {best['global_step']}" if np.isfinite(best["mean_return"]) else "none yet"
    return (f"step {global_step:>8}/{total} | SPS {int(global_step / max(time.time() - start_time, 1e-9)):>5} | episodes "
            f"{len(episode_log.returns):>5} | mean raw return (last 100) {recent} | best validation {validation}")


def snapshot_line(step: int, path: str, meta: dict) -> str:
    """A teacher script's line for a snapshot it saved (--snapshot-steps): where, its test and its cost so far."""
    return (f"snapshot at step {step} saved to {path}: test mean raw return {meta['evaluation']['mean_return']:.1f}, solved rate "
            f"{meta['evaluation']['solved_rate']}, cost {meta['cost']['env_steps']:,} env steps")


def read_updates(run_dir: str) -> dict:
    """{name: (global steps, values)} from a run's updates.csv ({} if it has none)."""
    path = os.path.join(run_dir, UPDATE_FILE)
    if not os.path.exists(path):
        return {}
    columns = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            steps, values = columns.setdefault(row["name"], ([], []))
            steps.append(int(row["global_step"]))
            values.append(float(row["value"]))
    return {name: (np.array(steps), np.array(values)) for name, (steps, values) in columns.items()}


def episode_sums(rewards: np.ndarray, dones: np.ndarray, running: np.ndarray) -> list:
    """Sum of rewards (a shaped reward, say) over each episode that ends in a rollout, in time then env order.

    running holds each env's partial sum of an episode begun in an earlier rollout; updated in place.
    """
    cumulative = np.cumsum(rewards, 0, dtype=np.float64) + running
    start = np.zeros_like(running)
    sums = []
    for t, i in zip(*np.nonzero(dones)):
        sums.append(float(cumulative[t, i] - start[i]))
        start[i] = cumulative[t, i]
    running[:] = cumulative[-1] - start
    return sums


def read_episodes(run_dir: str) -> dict:
    """Columns of a run's episodes.csv as numpy arrays."""
    with open(os.path.join(run_dir, EPISODE_FILE), newline="") as f:
        rows = list(csv.DictReader(f))
    columns = rows[0].keys() if rows else EPISODE_COLUMNS
    return {c: np.array([float(r[c]) for r in rows]) for c in columns}


def write_summary(run_dir: str, summary: dict):
    """summary.json marks a run as finished; written last, whole or not at all (a full disk leaves none), by the run's own
    process, once. It records the process's CPU-seconds so far (user + system, every thread, start-up included; a pack's
    whole process): a cost that a stopped process or a shared core does not inflate, as they do its wall seconds."""
    summary = {**summary, "cpu_seconds": round(time.process_time(), 1)}
    write_file(os.path.join(run_dir, SUMMARY_FILE), json.dumps(summary, indent=2), hint="a run folder holds one run")
