"""Deterministic evaluation of a saved policy: N episodes, fixed seeds, greedy actions, raw returns.

    python -m common.evaluate runs/<run_name>/agent.pt --episodes 10
"""

import csv
import os
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
import tyro

from common.checkpoint import check_network_meta, load_checkpoint, load_weights, save_checkpoint
from common.cli import check_flags, parse_args, raise_if_stopped, run_command
from common.networks import mlp

# Far from the seeds training uses (42 ... 1000), so evaluation episodes are not training episodes.
EVAL_SEED_OFFSET = 1_000_000
# The periodic evaluation during training: the same episodes at every evaluation, disjoint from training and tests.
PERIODIC_EVAL_SEED_OFFSET = 3_000_000
EVAL_FILE = "eval.csv"


def evaluate_policy(greedy_action, env_id: str, episodes: int = 100, seed: int = EVAL_SEED_OFFSET):
    """Raw returns and lengths of `episodes` episodes, episode i reset with seed + i.

    greedy_action maps a float32 observation batch of shape (1, obs_dim), a tensor, to an action: an index (greedy() makes
    one from a network; the periodic evaluation passes one that samples) or, for continuous actions, a vector within the
    action space's bounds.
    """
    env = gym.make(env_id)
    box = isinstance(env.action_space, gym.spaces.Box)  # continuous actions are clipped to the bounds as they are sent
    returns, lengths = [], []
    for i in range(episodes):
        raise_if_stopped()
        obs, _ = env.reset(seed=seed + i)
        done, total, length = False, 0.0, 0
        while not done:
            with torch.no_grad():
                action = greedy_action(torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0))
            obs, reward, terminated, truncated, _ = env.step(np.clip(action, env.action_space.low, env.action_space.high) if box else action)
            total += float(reward)
            length += 1
            done = terminated or truncated
        returns.append(total)
        lengths.append(length)
    env.close()
    return np.array(returns), np.array(lengths)


class StudentEvaluator:
    """The student alone, evaluated every `interval` env steps of training: `episodes` episodes (env seeds
    PERIODIC_EVAL_SEED_OFFSET + i, the same ones each time), acting as it trains, by sampling its policy.

    It has an env and a random generator of its own, so training never sees it: a run with evaluation gives
    the same training episodes as one without. Its env steps are not training samples but are counted
    (env_steps). Each evaluation is one row of eval.csv per episode and eval/return (their mean) in TensorBoard.
    """

    def __init__(self, env_id: str, run_dir: str, writer, interval: int, episodes: int, seed: int):
        self.env_id, self.writer, self.interval, self.episodes = env_id, writer, interval, episodes
        self.rng = np.random.default_rng([seed, PERIODIC_EVAL_SEED_OFFSET])
        self.next_step, self.env_steps, self.means = interval, 0, []
        self.file = open(os.path.join(run_dir, EVAL_FILE), "x", newline="") if interval > 0 else None
        if self.file:
            self.csv = csv.writer(self.file)
            self.csv.writerow(["global_step", "episode", "return", "length"])

    def maybe_evaluate(self, policy, global_step: int, final: bool = False, log_std: np.ndarray | None = None):
        """Evaluate policy (obs batch -> logits, numpy; or with log_std given, the mean of a diagonal Gaussian with that
        state-independent log std) if an evaluation is due at global_step; always at the end."""
        if self.file is None or not (global_step >= self.next_step or final):
            return
        while self.next_step <= global_step:
            self.next_step += self.interval

        def act(obs):  # a sample of softmax(logits), by the Gumbel-max trick, from the evaluator's own generator
            logits = policy(obs.numpy())[0]
            return int((logits + self.rng.gumbel(size=logits.shape)).argmax())

        std = None if log_std is None else np.exp(log_std)  # once an evaluation, not once a step

        def act_continuous(obs):  # a sample of the Gaussian policy (evaluate_policy clips it to the bounds)
            mean = policy(obs.numpy())[0]
            return (mean + std * self.rng.standard_normal(mean.shape)).astype(np.float32)

        returns, lengths = evaluate_policy(act if log_std is None else act_continuous, self.env_id, self.episodes, PERIODIC_EVAL_SEED_OFFSET)
        self.env_steps += int(lengths.sum())
        for i, (total, length) in enumerate(zip(returns, lengths)):
            self.csv.writerow([global_step, i + 1, f"{total:.4f}", length])
        self.file.flush()
        self.means.append(float(returns.mean()))
        self.writer.add_scalar("eval/return", self.means[-1], global_step)
        self.writer.add_scalar("eval/env_steps", self.env_steps, global_step)

    def summary(self) -> dict:
        return dict(eval_env_steps=self.env_steps, final_eval_return=self.means[-1] if self.means else None)

    def close(self):
        if self.file:
            self.file.close()


def read_evaluations(run_dir: str) -> dict:
    """{global_step: array of the episode returns of that evaluation} from a run's eval.csv ({} if it has none)."""
    path = os.path.join(run_dir, EVAL_FILE)
    if not os.path.exists(path):
        return {}
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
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
    """(actor network in eval mode, metadata) from a file written by save_agent."""
    payload = load_checkpoint(path, "agent")
    meta = payload["meta"]
    check_network_meta(meta, path)
    actor = mlp(meta["obs_dim"], meta["hidden_sizes"], meta["n_actions"])
    load_weights(actor, payload, path, probe_dim=meta["obs_dim"])
    return actor.eval().requires_grad_(False), meta


@dataclass
class Args:
    agent: tyro.conf.Positional[str]
    """path of an agent saved by ppo_baseline.py / ppo_prm.py with --save-model"""
    episodes: int = 10
    """number of evaluation episodes"""
    seed: int = EVAL_SEED_OFFSET
    """seed of the first evaluation episode (episode i uses seed + i)"""


def check_args(args: Args):
    check_flags(args, positive=("episodes",))


def main(args: Args):
    actor, meta = load_agent_actor(args.agent)
    returns, _ = evaluate_policy(greedy(actor), meta["env_id"], args.episodes, args.seed)
    print(summarize_returns(returns, meta["env_id"]))


if __name__ == "__main__":
    run_command(main, parse_args(Args), check_args)
