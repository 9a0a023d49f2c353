"""Evaluation: of a saved policy (N episodes, fixed seeds, greedy or mean actions, raw returns), and of the student during
training (StudentEvaluator).

    python -m common.evaluate runs/<run_name>/agent.pt --episodes 10          # greedy (discrete) or the mean action (continuous)
    python -m common.evaluate runs/<run_name>/agent.pt --episodes 10 --sample # its policy's samples
"""

import csv
import json
import os
import time
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
import tyro

from common.checkpoint import check_network_meta, load_checkpoint, load_weights, save_checkpoint
from common.env import clip, make_env
from common.cli import SEED_MAX, UserError, check_flags, parse_args, raise_if_stopped, run_command
from common.networks import mlp
from common.metrics import EVAL_WINDOW
from common.outputs import create

# Far from the seeds training uses (42 ... 1000), so evaluation episodes are not training episodes.
EVAL_SEED_OFFSET = 1_000_000
# The periodic evaluation during training: new start states each evaluation (3,000,000 + k), disjoint from training and tests.
PERIODIC_EVAL_SEED_OFFSET = 3_000_000
EVAL_FILE = "eval.csv"


def evaluate_policy(greedy_action, env_id: str, episodes: int = 100, seed: int = EVAL_SEED_OFFSET):
    """Raw returns and lengths of `episodes` episodes, episode i reset with seed + i.

    greedy_action maps a float32 observation batch of shape (1, obs_dim), a tensor, to an action: an index (greedy() makes
    one from a network; the periodic evaluation passes one that samples) or, for continuous actions, a vector within the
    action space's bounds.
    """
    env = make_env(env_id)
    box = isinstance(env.action_space, gym.spaces.Box)  # continuous actions are clipped to the bounds as they are sent
    returns, lengths = [], []
    for i in range(episodes):
        raise_if_stopped()
        obs, _ = env.reset(seed=seed + i)
        done, total, length = False, 0.0, 0
        while not done:
            with torch.no_grad():
                action = greedy_action(torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0))
            space = env.action_space
            obs, reward, terminated, truncated, _ = env.step(clip(action, space.low, space.high) if box else action)
            total += float(reward)
            length += 1
            done = terminated or truncated
        returns.append(total)
        lengths.append(length)
    env.close()
    return np.array(returns), np.array(lengths)


def run_episodes(envs: list, seeds, act):
    """Raw returns and lengths of one episode in each env, env i reset with seeds[i], all stepped together: act maps the
    observations of the envs still running (a float32 batch), their steps so far and their indices to their actions
    (action indices, or vectors clipped to the action space's bounds as they are sent)."""
    space = envs[0].action_space
    box = isinstance(space, gym.spaces.Box)
    obs = np.stack([env.reset(seed=int(seed))[0] for env, seed in zip(envs, seeds)]).astype(np.float32)
    returns, lengths, running = np.zeros(len(envs)), np.zeros(len(envs), np.int64), np.ones(len(envs), bool)
    while running.any():
        raise_if_stopped()
        index = np.flatnonzero(running)
        actions = act(obs[index], lengths[index], index)
        for i, action in zip(index, actions):
            obs[i], reward, terminated, truncated, _ = envs[i].step(clip(action, space.low, space.high) if box else int(action))
            returns[i] += float(reward)
            lengths[i] += 1
            running[i] = not (terminated or truncated)
    return returns, lengths


def play_episodes(envs, seed: int, act, episodes: int):
    """(raw observations (steps, num_envs, obs_dim), actions, episodes ended as collect_rollout lists them) of a frozen policy's
    play in a script's SameStepEnvs, one act call a step for all envs on their raw observations (a teacher learned on those),
    from their reset with seed until `episodes` episodes ended; the others' unfinished episodes are cut there."""
    envs.reset(seed=seed)
    obs, actions, ended = [], [], []
    while len(ended) < episodes:
        obs.append(envs.raw_obs)
        actions.append(act(envs.raw_obs))
        ended += [(len(obs) - 1, *episode) for episode in envs.step(actions[-1])[5]]
    return np.stack(obs), np.stack(actions), ended


MODES = ("deterministic", "sampled")


class StudentEvaluator:
    """The student alone, evaluated every `interval` env steps of training and at the end: `episodes` episodes acting
    deterministically (its greedy action, or its Gaussian's mean) and the same start states sampled as it trains (a
    Q-learner's: epsilon-greedy at .epsilon). Each evaluation has start states of its own (env seeds PERIODIC_EVAL_SEED_OFFSET
    + k * episodes + i at the k-th), held out from training's: a final score over the last 3 evaluations is 3 * episodes
    distinct states.

    It has envs and a random generator of its own, so training never sees it: a run with evaluation gives the same
    training episodes as one without. Its env steps are not training samples but are counted (env_steps). Each episode is
    a row of eval.csv (global_step, mode, episode, seed, return, length); eval/return and eval/return_sampled in TensorBoard.
    """

    def __init__(self, env_id: str, run_dir: str, writer, interval: int, episodes: int, seed: int):
        self.env_id, self.writer, self.interval, self.episodes = env_id, writer, interval, episodes
        self.rng = np.random.default_rng([seed, PERIODIC_EVAL_SEED_OFFSET])
        self.next_step, self.env_steps, self.count, self.means = interval, 0, 0, {mode: [] for mode in MODES}
        self.seconds = 0.0  # spent in its evaluations (in a pack's, the whole pack's: they step together)
        self.epsilon = None  # a Q-learner's sampled mode: epsilon-greedy at this epsilon (its behaviour policy), not a softmax of Q
        self.file = create(os.path.join(run_dir, EVAL_FILE), newline="") if interval > 0 else None
        if self.file:
            self.csv = csv.writer(self.file)
            self.csv.writerow(["global_step", "mode", "episode", "seed", "return", "length"])
            self.envs = [make_env(env_id) for _ in range(2 * episodes)]

    def due(self, global_step: int, final: bool = False) -> bool:
        """Whether an evaluation is due at global_step: every interval steps, and always at the end."""
        return self.file is not None and (global_step >= self.next_step or final)

    def env_seeds(self) -> np.ndarray:
        """The env seeds of this evaluation's episodes: its n start states, deterministic then sampled."""
        seeds = PERIODIC_EVAL_SEED_OFFSET + self.count * self.episodes + np.arange(self.episodes)
        return np.concatenate([seeds, seeds])

    def actor(self, policy, log_std: np.ndarray | None = None, normalize=None):
        """act(obs, index) for this evaluation's envs: policy (obs batch -> logits, numpy; or with log_std given, the mean of a
        diagonal Gaussian with that state-independent log std) on what normalize makes of a raw observation (a normalising
        wrapper's statistics, as they stand: evaluation updates nothing)."""
        n = self.episodes
        std = None if log_std is None else np.exp(log_std)  # once an evaluation, not once a step

        def act(obs, index):  # envs 0..n-1 act deterministically, n..2n-1 sample (Gumbel-max for logits), from its own RNG
            out, sampled = policy(normalize(obs) if normalize else obs), index >= n
            if self.epsilon is not None:
                explore = sampled & (self.rng.random(len(out)) < self.epsilon)
                return np.where(explore, self.rng.integers(out.shape[-1], size=len(out)), out.argmax(-1))
            if std is None:
                return np.where(sampled, (out + self.rng.gumbel(size=out.shape)).argmax(-1), out.argmax(-1))
            return (out + sampled[:, None] * std * self.rng.standard_normal(out.shape)).astype(np.float32)

        return act

    def record(self, global_step: int, returns: np.ndarray, lengths: np.ndarray, seconds: float):
        """This evaluation's episodes (in env order), which took seconds: rows of eval.csv and means in TensorBoard; the next
        one is set."""
        while self.next_step <= global_step:
            self.next_step += self.interval
        n, seeds = self.episodes, self.env_seeds()
        self.count += 1
        self.env_steps += int(lengths.sum())
        self.seconds += seconds
        for k, (total, length) in enumerate(zip(returns, lengths)):
            self.csv.writerow([global_step, MODES[k // n], k % n + 1, seeds[k], f"{total:.4f}", length])
        self.file.flush()
        for m, mode in enumerate(MODES):
            self.means[mode].append(float(returns[m * n:(m + 1) * n].mean()))
        self.writer.add_scalar("eval/return", self.means["deterministic"][-1], global_step)
        self.writer.add_scalar("eval/return_sampled", self.means["sampled"][-1], global_step)
        self.writer.add_scalar("eval/env_steps", self.env_steps, global_step)

    def summary(self) -> dict:
        """The student alone at the end, each mode: eval_last_return, the last evaluation's mean, and eval_final_return, the mean
        of the last EVAL_WINDOW evaluations' episodes (what reports rank on, as runs.csv's eval_final_return); None unevaluated."""
        out = dict(eval_env_steps=self.env_steps, eval_seconds=self.seconds)
        if self.epsilon is not None:
            out["eval_sampled_epsilon"] = self.epsilon
        for mode, suffix in (("deterministic", ""), ("sampled", "_sampled")):
            means = self.means[mode]
            out[f"eval_last_return{suffix}"] = means[-1] if means else None
            out[f"eval_final_return{suffix}"] = float(np.mean(means[-EVAL_WINDOW:])) if means else None
        return out

    def close(self):
        if self.file:
            self.file.close()
            for env in self.envs:
                env.close()


def evaluate_students(evaluators: list, policies: list, global_step: int, final=False, log_stds=None, normalizes=None):
    """The evaluations due at global_step (final: one flag for all, or one a student) of several students, a pack's seeds,
    whose episodes step together: one run_episodes over all their envs, each student acting on its own envs as alone (its
    policy, log std, normalisation and RNG stream, drawn in the same order), so each eval.csv is the one its evaluation alone
    writes. Each student's forward stays its own matmul over its own running envs: BLAS rounds a row differently with the
    row count (its blocking), so one stacked forward over the pack would change the actions. See StudentEvaluator.actor."""
    count = len(evaluators)
    finals = final if isinstance(final, list) else [final] * count
    log_stds, normalizes = log_stds or [None] * count, normalizes or [None] * count
    due = [k for k in range(count) if evaluators[k].due(global_step, finals[k])]
    if not due:
        return
    acts = [evaluators[k].actor(policies[k], log_stds[k], normalizes[k]) for k in due]
    starts = np.cumsum([0] + [len(evaluators[k].envs) for k in due])  # student j's envs: starts[j] .. starts[j + 1] - 1

    def act(obs, _, index):  # index is sorted: each student's running envs are one slice of it
        bounds = np.searchsorted(index, starts)
        return np.concatenate([student(obs[a:b], index[a:b] - first)
                               for student, first, a, b in zip(acts, starts, bounds[:-1], bounds[1:]) if b > a])

    start = time.time()
    returns, lengths = run_episodes([env for k in due for env in evaluators[k].envs],
                                    np.concatenate([evaluators[k].env_seeds() for k in due]), act)
    for k, a, b in zip(due, starts[:-1], starts[1:]):
        evaluators[k].record(global_step, returns[a:b], lengths[a:b], time.time() - start)


def read_evaluations(run_dir: str, mode: str = "deterministic") -> dict:
    """{global_step: array of the episode returns of that evaluation} in one mode, from a run's eval.csv ({} if it has none)."""
    path = os.path.join(run_dir, EVAL_FILE)
    if not os.path.exists(path):
        return {}
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r.get("mode", "sampled") == mode]
    steps = sorted({int(r["global_step"]) for r in rows})
    return {step: np.array([float(r["return"]) for r in rows if int(r["global_step"]) == step]) for step in steps}


def greedy(q_or_logits: torch.nn.Module):
    """The argmax action of a network (a Q-network or an actor's logits), for evaluate_policy."""
    return lambda obs: q_or_logits(obs).argmax(-1).item()


def reward_threshold(env_id: str) -> float | None:
    """The env's own "solved" return (gymnasium's spec: 200 for LunarLander), None where it has none."""
    return gym.spec(env_id).reward_threshold


def summarize_returns(returns: np.ndarray, env_id: str) -> dict:
    """Mean, sample std (ddof=1) and solved rate: the share of episodes whose raw return reaches the env's
    reward_threshold (the paper's "win-rate" on LunarLander; None for an env without a threshold)."""
    threshold = reward_threshold(env_id)
    return {
        "episodes": int(len(returns)),
        "mean_return": float(np.mean(returns)),
        "std_return": float(np.std(returns, ddof=1)) if len(returns) > 1 else float("nan"),
        "solved_rate": None if threshold is None else float(np.mean(returns >= threshold)),
        "reward_threshold": threshold,
    }


def save_agent(path: str, actor: torch.nn.Module, meta: dict):
    """A PPO actor with what rebuilding it needs (env_id, obs_dim, n_actions, hidden_sizes)."""
    save_checkpoint(path, "agent", meta, actor.state_dict())


def load_agent_actor(path: str):
    """(actor network in eval mode, metadata) from a file written by save_agent; UserError in one line if it does not fit."""
    payload = load_checkpoint(path, "agent")
    meta = payload["meta"]
    check_network_meta(meta, path)
    actor = mlp(meta["obs_dim"], meta["hidden_sizes"], meta["n_actions"])
    load_weights(actor, payload, path, probe_dim=meta["obs_dim"])
    for key, size in (("obs_mean", meta["obs_dim"]), ("obs_var", meta["obs_dim"]), ("log_std", meta["n_actions"])):
        value = meta.get(key)
        fits = isinstance(value, list) and len(value) == size and all(isinstance(v, float) and np.isfinite(v) for v in value)
        if value is not None and not fits:
            raise UserError(f"{path}: its metadata {key} is not {size} finite numbers")
    return actor.eval().requires_grad_(False), meta


def agent_policy(actor: torch.nn.Module, meta: dict, sample: bool, rng: np.random.Generator):
    """act(obs batch, steps, index) for run_episodes from a saved agent: its greedy action or, continuous, its Gaussian's
    mean; sample=True draws from its policy instead. Observations are normalised by the statistics it was saved with."""
    mean, var = meta.get("obs_mean"), meta.get("obs_var")
    continuous = meta.get("action_space") == "continuous"
    std = np.exp(np.array(meta.get("log_std", [0.0] * meta["n_actions"])))

    def act(obs, _, __):
        if mean is not None:
            obs = np.clip((obs - np.array(mean)) / np.sqrt(np.array(var) + meta.get("obs_epsilon", 1e-8)), -meta.get("obs_clip", 10.0),
                          meta.get("obs_clip", 10.0)).astype(np.float32)
        with torch.no_grad():
            out = actor(torch.from_numpy(obs)).numpy()
        if continuous:
            return out + std * rng.standard_normal(out.shape) if sample else out
        return (out + rng.gumbel(size=out.shape)).argmax(-1) if sample else out.argmax(-1)

    return act


@dataclass
class Args:
    agent: tyro.conf.Positional[str]
    """path of an agent saved by a ppo_*.py script with --save-model"""
    episodes: int = 10
    """number of evaluation episodes"""
    seed: int = EVAL_SEED_OFFSET
    """seed of the first evaluation episode (episode i uses seed + i)"""
    sample: bool = False
    """sample the policy's actions (softmax of its logits; its Gaussian) instead of its greedy action or its Gaussian's mean"""
    json: bool = False
    """print the result as one JSON object (for machines) instead of a sentence"""


def check_args(args: Args):
    check_flags(args, positive=("episodes",))
    if args.seed + args.episodes - 1 > SEED_MAX:
        raise UserError(f"--seed + --episodes - 1 must be at most {SEED_MAX} (episode i uses seed + i), not "
                        f"{args.seed + args.episodes - 1}")


def main(args: Args):
    actor, meta = load_agent_actor(args.agent)
    envs = [make_env(meta["env_id"]) for _ in range(args.episodes)]
    try:
        act = agent_policy(actor, meta, args.sample, np.random.default_rng(args.seed))
        returns, _ = run_episodes(envs, args.seed + np.arange(args.episodes), act)
    finally:
        for env in envs:
            env.close()
    deterministic = "the mean action" if meta.get("action_space") == "continuous" else "greedy"
    result = {**summarize_returns(returns, meta["env_id"]), "actions": "sampled" if args.sample else deterministic}
    if args.json:
        finite = {k: None if v != v else v for k, v in result.items()}  # one episode's std, NaN, as null: JSON has no NaN
        print(json.dumps({"agent": args.agent, "env_id": meta["env_id"], **finite}))
    else:
        solved = "" if result["solved_rate"] is None else f", solved {result['solved_rate']:.0%} (return >= {result['reward_threshold']:g})"
        spread = "" if result["episodes"] < 2 else f" ± {result['std_return']:.1f} (sample std)"
        print(f"{args.agent} on {meta['env_id']}, {result['actions']}: mean raw return {result['mean_return']:.1f}{spread} over "
              f"{result['episodes']} episodes (seeds {args.seed}..{args.seed + args.episodes - 1}){solved}")
    return returns


if __name__ == "__main__":
    run_command(main, parse_args(Args), check_args)
