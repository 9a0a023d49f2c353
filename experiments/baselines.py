"""The random policy's raw return on each task: the zero of the normalised scores the multi-task reports aggregate.

    python -m experiments.baselines    # -> results/random_baselines.json (100 episodes a task, held-out seeds)
"""

import json
import sys
from dataclasses import dataclass

import numpy as np

from common.cli import check_flags, parse_args, raise_if_stopped, run_command
from common.env import make_env
from common.outputs import claim, command_line, regenerates, write_json
from common.teacher import RANDOM_BASELINES
from experiments.suites import SUITE_TASKS

RANDOM_SEED_OFFSET = 6_000_000  # held out from every other use of seeds here
BASELINES = RANDOM_BASELINES  # common/teacher.py's: the QDagger schedule reads the same file


@dataclass
class Args:
    episodes: int = 100
    """episodes a task, uniformly random actions"""
    out: str = BASELINES
    """where the returns go (JSON), with the command that made them (an existing file only if this same command made it)"""
    overwrite: bool = False
    """replace an existing --out that another command made"""


def random_returns(env_id: str, episodes: int) -> list:
    env = make_env(env_id)
    env.action_space.seed(RANDOM_SEED_OFFSET)
    returns = []
    for i in range(episodes):
        raise_if_stopped()
        env.reset(seed=RANDOM_SEED_OFFSET + i)
        total, done = 0.0, False
        while not done:
            _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            total, done = total + float(reward), terminated or truncated
        returns.append(total)
    env.close()
    return returns


def load() -> dict:
    """{env_id: mean raw return of the random policy} from the committed file."""
    with open(BASELINES) as f:
        return {env_id: entry["mean"] for env_id, entry in json.load(f)["tasks"].items()}


def check_args(args: Args):
    check_flags(args, positive=("episodes",))
    args.command = command_line("python -m experiments.baselines", sys.argv[1:])
    args.replace = args.overwrite or regenerates(args.out, args.command)
    claim([args.out], args.replace)


def main(args: Args):
    env_ids = sorted({task.env_id for tasks in SUITE_TASKS.values() for task in tasks})
    tasks = {}
    for env_id in env_ids:
        returns = random_returns(env_id, args.episodes)
        tasks[env_id] = dict(mean=float(np.mean(returns)), std=float(np.std(returns, ddof=1)), episodes=len(returns),
                             seeds=f"{RANDOM_SEED_OFFSET}..{RANDOM_SEED_OFFSET + args.episodes - 1}")
        print(env_id, tasks[env_id])
    write_json(args.out, dict(command=args.command, tasks=tasks), args.replace, indent=1)


if __name__ == "__main__":
    run_command(main, parse_args(Args), check_args)
