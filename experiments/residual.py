"""The teacher's Bellman residual on each control task: the part of -regret that is not potential-based shaping.

For a teacher Q with Phi = max_a Q and delta = Q(s, a) - r - gamma Phi(s') on the transition taken (Phi(s') = 0 after a
termination), -regret(s, a) = Q(s, a) - Phi(s) = r + gamma Phi(s') - Phi(s) + delta. PRM at alpha is then
(1 + alpha) r + alpha (gamma Phi(s') - Phi(s)) + alpha delta. Measured on episodes with
held-out seeds acted by the teacher (greedy), by it with 30% random actions, and uniformly at random, with gamma the
teacher's own and the learner's (0.99; where they differ, PRM's shaping is off by (0.99 - gamma_teacher) Phi(s')).

    python -m experiments.residual --out results/controls/residual.json
"""

import os
import sys
from dataclasses import dataclass

import numpy as np
import torch

from common.cli import check_flags, parse_args, raise_if_stopped, run_command
from common.env import make_env
from common.outputs import claim, command_line, regenerates, write_json
from experiments.suites import ROOT

RESIDUAL_SEED_OFFSET = 5_000_000  # held out from every other use of seeds here
LEARNER_GAMMA = 0.99  # ppo_prm.py's gamma, the paper's


@dataclass
class Args:
    out: str = "results/controls/residual.json"
    """where the measurement goes (JSON), with the command that made it (an existing file only if this same command made it)"""
    overwrite: bool = False
    """replace an existing --out that another command made"""
    episodes: int = 20
    """episodes a task and policy"""
    env_ids: tuple[str, ...] = ("LunarLander-v3", "MountainCar-v0")
    """the tasks (delayed LunarLander shares LunarLander's dynamics, reward and teacher)"""


def teacher_gamma(env_id: str) -> float:
    """The discount the teacher was trained with: train_teacher.py's preset for its env (its default otherwise)."""
    import train_teacher

    return float(train_teacher.PRESETS.get(env_id, {}).get("gamma", train_teacher.Args.gamma))


def transitions(env_id: str, q_network, policy: str, episodes: int, rng: np.random.Generator) -> dict:
    """(obs, action, reward, next_obs, terminated) of `episodes` episodes acted by policy: greedy, epsilon0.3 or random."""
    env = make_env(env_id)
    out = {k: [] for k in ("obs", "action", "reward", "next_obs", "terminated")}
    for i in range(episodes):
        raise_if_stopped()
        obs, _ = env.reset(seed=RESIDUAL_SEED_OFFSET + i)
        done = False
        while not done:
            with torch.no_grad():
                greedy = int(q_network(torch.as_tensor(obs, dtype=torch.float32)[None]).argmax())
            explore = policy == "random" or (policy == "epsilon0.3" and rng.random() < 0.3)
            action = int(rng.integers(env.action_space.n)) if explore else greedy
            next_obs, reward, terminated, truncated, _ = env.step(action)
            for key, value in zip(out, (obs, action, reward, next_obs, terminated)):
                out[key].append(value)
            obs, done = next_obs, terminated or truncated
    env.close()
    return {k: np.array(v, np.float32 if k in ("obs", "next_obs", "reward") else None) for k, v in out.items()}


def measure(env_id: str, policy: str, episodes: int) -> dict:
    from common.teacher import default_teacher, load_teacher

    q_network, meta = load_teacher(default_teacher(env_id))
    assert meta["env_id"] == env_id, meta["env_id"]
    data = transitions(env_id, q_network, policy, episodes, np.random.default_rng(0))
    with torch.no_grad():
        q = q_network(torch.from_numpy(data["obs"])).numpy()
        phi_next = q_network(torch.from_numpy(data["next_obs"])).max(-1).values.numpy() * (1 - data["terminated"])
    q_taken = q[np.arange(len(q)), data["action"].astype(int)]
    gamma = float(meta.get("gamma", teacher_gamma(env_id)))  # newer teacher files record it; the shipped ones follow the presets
    delta = q_taken - data["reward"] - gamma * phi_next
    delta_learner = q_taken - data["reward"] - LEARNER_GAMMA * phi_next
    return dict(env_id=env_id, policy=policy, episodes=episodes, transitions=len(delta), gamma=gamma, mean=float(delta.mean()),
                std=float(delta.std(ddof=1)), mean_abs=float(np.abs(delta).mean()), mean_learner_gamma=float(delta_learner.mean()),
                mean_abs_reward=float(np.abs(data["reward"]).mean()), mean_abs_regret=float((q.max(-1) - q_taken).mean()))


def check_args(args: Args):
    check_flags(args, positive=("episodes",))
    args.out = os.path.join(ROOT, args.out) if not os.path.isabs(args.out) else args.out
    args.command = command_line("python -m experiments.residual", sys.argv[1:])
    args.replace = args.overwrite or regenerates(args.out, args.command)
    claim([args.out], args.replace)


def main(args: Args):
    torch.set_num_threads(1)
    rows = [measure(env_id, policy, args.episodes) for env_id in args.env_ids for policy in ("greedy", "epsilon0.3", "random")]
    write_json(args.out, dict(command=args.command, rows=rows), args.replace, indent=1)
    for row in rows:
        print(row)


if __name__ == "__main__":
    run_command(main, parse_args(Args), check_args)
