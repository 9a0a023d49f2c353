"""Deterministic evaluation of a saved policy: N episodes, fixed seeds, greedy actions, raw returns.

    python -m common.evaluate runs/<run_name>/agent.pt --episodes 10
"""

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch

from common.checkpoint import load_checkpoint, load_weights, save_checkpoint
from common.cli import run_command
from common.networks import mlp

# Far from the seeds training uses (42 ... 1000), so evaluation episodes are not training episodes.
EVAL_SEED_OFFSET = 1_000_000
SOLVED_RETURN = 200.0


def evaluate_policy(greedy_action, env_id: str, episodes: int = 100, seed: int = EVAL_SEED_OFFSET):
    """Raw returns and lengths of `episodes` episodes, episode i reset with seed + i.

    greedy_action maps a float32 observation batch of shape (1, obs_dim) to an action index.
    """
    env = gym.make(env_id)
    returns, lengths = [], []
    for i in range(episodes):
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


def summarize_returns(returns: np.ndarray) -> dict:
    """Mean, std and landing rate (share of episodes with raw return >= 200, the paper's win-rate)."""
    return {
        "episodes": int(len(returns)),
        "mean_return": float(np.mean(returns)),
        "std_return": float(np.std(returns)),
        "landing_rate": float(np.mean(returns >= SOLVED_RETURN)),
    }


def save_agent(path: str, actor: torch.nn.Module, meta: dict):
    """A PPO actor with what rebuilding it needs (env_id, obs_dim, n_actions, hidden_sizes)."""
    save_checkpoint(path, "agent", meta, actor.state_dict())


def load_agent_actor(path: str):
    """(actor network in eval mode, metadata) from a file written by save_agent."""
    payload = load_checkpoint(path, "agent")
    meta = payload["meta"]
    actor = mlp(meta["obs_dim"], meta["hidden_sizes"], meta["n_actions"])
    load_weights(actor, payload, path)
    return actor.eval().requires_grad_(False), meta


@dataclass
class Args:
    agent: str
    """path of an agent saved by ppo_baseline.py / ppo_prm.py with --save-model"""
    episodes: int = 10
    """number of evaluation episodes"""
    seed: int = EVAL_SEED_OFFSET
    """seed of the first evaluation episode (episode i uses seed + i)"""


def main(args: Args):
    actor, meta = load_agent_actor(args.agent)
    returns, _ = evaluate_policy(greedy(actor), meta["env_id"], args.episodes, args.seed)
    print(summarize_returns(returns))


if __name__ == "__main__":
    import tyro

    run_command(main, tyro.cli(Args))
