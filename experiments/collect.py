"""A run folder -> its metrics row: the paper's metrics on the training episodes, the student alone's evaluations (both
modes), the diagnostics a report quotes (from updates.csv) and the run's cost in env steps."""

import csv
import io
import json
import os

import numpy as np

from common.evaluate import read_evaluations
from common.metrics import SUMMARY_FILE, read_episodes, read_updates
from common.outputs import write_file
from experiments.suites import EVAL_INTERVAL, EVAL_WINDOW, ROOT, Run, task_threshold

LATE_EVALUATIONS = 5  # a run's last evaluations whose spread says whether it swings or collapses late


def moving_average(returns: np.ndarray, window: int = 100) -> np.ndarray:
    """Mean of the last `window` returns at each episode, from the first full window on."""
    if len(returns) < window:
        return np.array([])
    cumsum = np.cumsum(np.insert(np.asarray(returns, float), 0, 0.0))
    return (cumsum[window:] - cumsum[:-window]) / window


def episodes_to_solve(returns: np.ndarray, threshold: float = 200.0, window: int = 100):
    """(episode, solved): the first episode (1-based) whose `window`-episode moving average reaches
    threshold; a run that never does is censored: (number of episodes it ran, False)."""
    ma = moving_average(returns, window)
    hits = np.flatnonzero(ma >= threshold)
    if len(hits):
        return int(hits[0]) + window, True
    return len(returns), False


def steps_to_solve(returns: np.ndarray, global_steps: np.ndarray, total_steps: int, threshold: float = 200.0, window: int = 100):
    """(env step, solved): the env step at which the `window`-episode moving average first reaches threshold.

    Unlike episodes to solve, this does not depend on how long the episodes are (a per-step penalty such as
    regret makes them shorter). A run that never gets there is censored at total_steps.
    """
    ma = moving_average(returns, window)
    hits = np.flatnonzero(ma >= threshold)
    if len(hits):
        return int(global_steps[hits[0] + window - 1]), True
    return int(total_steps), False


def final_average(returns: np.ndarray, last: int = 100) -> float:
    """Metric 2: mean raw return of the last `last` episodes (all of them if the run had fewer)."""
    return float(np.mean(returns[-last:])) if len(returns) else float("nan")


def stability(returns: np.ndarray, window: int = 100) -> float:
    """Metric 3: std of the `window`-episode moving average over the second half of the run's episodes.

    The first half is left out because there the moving average climbs from random-policy returns, so
    its spread would measure learning speed, not stability. NaN when no full window ends in that half.
    """
    ma = moving_average(returns, window)  # ma[k] ends at episode k + window
    ends = np.arange(len(ma)) + window
    second_half = ma[ends > len(returns) / 2]
    return float(np.std(second_half)) if len(second_half) else float("nan")


def pooled_finals(evaluations: dict) -> list:
    """The student-alone return after each evaluation: the mean of the episodes of the last EVAL_WINDOW evaluations."""
    steps = sorted(evaluations)
    return [float(np.concatenate([evaluations[s] for s in steps[max(0, k - EVAL_WINDOW + 1): k + 1]]).mean()) for k in range(len(steps))]


def student_alone_metrics(folder: str, student_steps: int, threshold: float) -> dict:
    """From eval.csv: the final return of the student alone, deterministic and sampled (the mean of the last EVAL_WINDOW
    evaluations' episodes), the env step of the first evaluation at which the deterministic one reaches threshold
    (censored at the run's steps), and how far its last LATE_EVALUATIONS evaluations' means spread (max - min)."""
    out = {}
    for mode, suffix in (("deterministic", ""), ("sampled", "_sampled")):
        evaluations = read_evaluations(folder, mode)
        pooled = pooled_finals(evaluations)
        out[f"eval_final_return{suffix}"] = pooled[-1] if pooled else float("nan")
        if not suffix:
            steps = sorted(evaluations)
            hits = [k for k in range(EVAL_WINDOW - 1, len(steps)) if pooled[k] >= threshold]
            late = [float(np.mean(evaluations[step])) for step in steps[-LATE_EVALUATIONS:]]  # each evaluation's own mean
            out.update(eval_steps_to_solve=steps[hits[0]] if hits else student_steps, eval_solved=bool(hits),
                       eval_late_spread=float(np.ptp(late)) if len(late) == LATE_EVALUATIONS else float("nan"))
            first_read_out = steps[EVAL_WINDOW - 1] if len(steps) >= EVAL_WINDOW else EVAL_WINDOW * EVAL_INTERVAL  # its 3rd's step
    out["eval_first_read_out"] = first_read_out  # the first step a final return can be read at
    return out


def budget_spent(curriculum: tuple, rollout_steps: int) -> int:
    """The env steps a JSRL run had spent at its rollout step rollout_steps: those plus its curriculum's evaluations up to
    then. curriculum: (steps, cumulative counts), as its updates.csv logs them at each update that evaluated."""
    before = [value for step, value in zip(*curriculum) if step <= rollout_steps]
    return int(rollout_steps + (before[-1] if before else 0))


def return_at_budget(evaluations: dict, budget: int) -> tuple:
    """A run's student-alone return as it stood at env step budget: the mean of the episodes of its last EVAL_WINDOW
    evaluations made at or before budget; NaN before EVAL_WINDOW of them. Returns (value, censored): censored when the run
    ended before the budget, so the value is its last one, a run with fewer steps than the budget."""
    steps = [step for step in sorted(evaluations) if step <= budget]
    if len(steps) < EVAL_WINDOW:
        return float("nan"), False
    return float(np.concatenate([evaluations[step] for step in steps[-EVAL_WINDOW:]]).mean()), budget > max(evaluations)


def break_even(curve: list, target: float) -> tuple:
    """(first, settled): the first step at which a mean curve ((step, mean) pairs) reaches target, and the step from which it
    stays at or above it to its end; each None if there is none (a NaN counts as below)."""
    first = next((step for step, mean in curve if mean >= target), None)
    below = [k for k, (_, mean) in enumerate(curve) if not mean >= target]
    settled = None if below and below[-1] == len(curve) - 1 else curve[below[-1] + 1 if below else 0][0]
    return first, settled


def diagnostics(folder: str) -> dict:
    """What a report quotes of a run's updates.csv: a score's scale (regret, |reward|, the score) at the first and the last
    update, the teacher's agreement and the critic's explained variance late (the mean over the last fifth of updates)."""
    updates, out = read_updates(folder), {}
    for name, key in (("prm/regret_mean", "regret"), ("prm/abs_reward_mean", "abs_reward"), ("prm/score_mean", "score")):
        if name in updates:
            out[f"{key}_start"], out[f"{key}_end"] = float(updates[name][1][0]), float(updates[name][1][-1])
    for name, key in (("prm/teacher_agreement", "teacher_agreement"), ("kick/teacher_agreement", "teacher_agreement"),
                      ("prm/teacher_better_share", "teacher_better_share"), ("losses/explained_variance", "explained_variance"),
                      ("jsrl/guide_share", "guide_share_late")):
        if name in updates:
            values = updates[name][1]
            out[key] = float(np.nanmean(values[-max(1, len(values) // 5):]))
    if "jsrl/guide_steps" in updates:
        steps, h = updates["jsrl/guide_steps"]
        out["guide_zero_at"] = int(steps[np.flatnonzero(h == 0)[0]]) if (h == 0).any() else None
    return out


def run_metrics(run: Run, runs_dir: str, args, teacher_cost: int) -> dict:
    """The row of runs.csv for a finished run."""
    folder = run.folder(runs_dir)
    episodes = read_episodes(folder)
    returns, cell = episodes["return"], run.cell
    threshold = task_threshold(cell.task, args)
    with open(os.path.join(folder, SUMMARY_FILE)) as f:
        summary = json.load(f)
    student_steps = int(summary["global_step"])
    solve_episode, solved = episodes_to_solve(returns, threshold, args.window)
    solve_step, _ = steps_to_solve(returns, episodes["global_step"], student_steps, threshold, args.window)
    extra_steps = int(summary.get("curriculum_env_steps", 0))  # JSRL's evaluations of the combined policy
    alone = student_alone_metrics(folder, student_steps, threshold)
    if extra_steps:  # JSRL's times in the env steps it had spent, its curriculum's evaluations too, as its budget counts them
        curriculum = read_updates(folder)["jsrl/curriculum_env_steps"]
        for key in ("eval_steps_to_solve", "eval_first_read_out"):
            alone[key] = budget_spent(curriculum, alone[key])
        solve_step = budget_spent(curriculum, solve_step)
    return dict(task=cell.task.name, cell=cell.key, method=run.method, seed=run.seed, alpha=cell.alpha if cell.prm_script else "",
                teacher=cell.teacher_file or "", episodes=len(returns), episodes_to_solve=solve_episode, solved=solved,
                env_steps_to_solve=solve_step, final_100_return=final_average(returns, args.window),
                stability=stability(returns, args.window), final_100_length=final_average(episodes["length"], args.window),
                **alone,
                guided_share=episodes["guided_steps"].sum() / student_steps if "guided_steps" in episodes else 0.0,
                student_env_steps=student_steps, curriculum_env_steps=extra_steps, teacher_env_steps=teacher_cost,
                env_steps_with_teacher=student_steps + extra_steps + teacher_cost, eval_env_steps=summary.get("eval_env_steps", 0),
                sps=summary.get("sps"), seconds=round(summary.get("seconds", float("nan")), 1),
                cpu_seconds=summary.get("cpu_seconds", float("nan")),
                seeds_in_process=summary.get("seeds_in_process", 1), **diagnostics(folder),
                code_version=summary.get("code_version", "unknown"), cpu=summary.get("cpu", "unknown"))


def write_runs_csv(rows: list, path: str, replace: bool = False):
    """Every row, with every column any row has (empty where a run has none), in a fixed order."""
    columns = list(dict.fromkeys(key for row in rows for key in row)) or ["task", "cell"]
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=columns)
    writer.writeheader()
    writer.writerows(rows)
    write_file(path, text.getvalue(), replace)


def teacher_info(path: str) -> dict:
    """A teacher file's test (mean, std, episodes, solved rate), its cost in env steps (its training steps, marked a bound,
    where the file records no cost), the command that made it, and for a ladder rung its cost without the other rungs'
    tests: all from the JSON beside it."""
    with open(os.path.join(ROOT, os.path.splitext(path)[0] + ".json")) as f:
        meta = json.load(f)
    evaluation, cost = meta.get("evaluation", {}), meta.get("cost", {})
    env_steps = cost.get("env_steps")
    return dict(path=path, env_id=meta["env_id"], mean=evaluation.get("mean_return", float("nan")),
                std=evaluation.get("std_return", float("nan")), episodes=evaluation.get("episodes", 0),
                solved_rate=evaluation.get("solved_rate"), cost=int(env_steps if env_steps is not None else meta["total_timesteps"]),
                cost_is_bound=env_steps is None, command=meta.get("command", "unknown"), train_steps=cost.get("train_env_steps"),
                cost_alone=int((env_steps or meta["total_timesteps"]) - cost.get("snapshot_test_env_steps", 0)),
                test_env_steps=cost.get("test_env_steps"), source=meta.get("source", "trained here"))
