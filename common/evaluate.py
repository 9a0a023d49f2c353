"""Deterministic evaluation of a saved policy: N episodes, fixed seeds, greedy actions, raw returns.

    python -m common.evaluate runs/<run_name>/agent.pt --episodes 10
"""

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
import tyro

from common.checkpoint import check_network_meta, load_checkpoint, load_weights, save_checkpoint
from common.cli import check_flags, raise_if_stopped, run_command
from common.networks import mlp

# Far from the seeds training uses (42 ... 1000), so evaluation episodes are not training episodes.
EVAL_SEED_OFFSET = 1_000_000


def evaluate_policy(greedy_action, env_id: str, episodes: int = 100, seed: int = EVAL_SEED_OFFSET):
    """Raw returns and lengths of `episodes` episodes, episode i reset with seed + i.

    greedy_action maps a float32 observation batch of shape (1, obs_dim) to an action index.
    """
    env = gym.make(env_id)
    returns, lengths = [], []
    for i in range(episodes):
        raise_if_stopped()
        obs, _ = env.reset(seed=seed + i)
        done, total, length = False, 0.0, 0
        while not done:
            with torch.no_grad():
                action = greedy_action(torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0))
            obs, reward, terminated, truncated, _ = env.step(int(action))
            total += float(reward)
            length += 1
            done = terminated or truncated
        returns.append(total)
        lengths.append(length)
    env.close()
    return np.array(returns), np.array(lengths)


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
    run_command(main, tyro.cli(Args), check_args)
