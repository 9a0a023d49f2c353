"""Jump-start RL's curriculum (Uchendu et al. 2022, arXiv:2204.02372), the one its two learners share (ppo_jsrl.py, dqn_jsrl.py):
the guide's horizon h and the evaluations of the combined policy that step it down."""

import numpy as np

from common.env import make_env
from common.evaluate import run_episodes

JSRL_EVAL_SEED_OFFSET = 4_000_000  # the combined policy's evaluations' env seeds (see JumpStartCurriculum.evaluate_if_due)


class JumpStartCurriculum:
    """The guide's horizon h through the stages first, ..., 0 (equal steps), by JSRL's rule: after each evaluation of the
    combined policy, h steps down once the mean of the last `window` evaluations is at least best - tolerance * |best|.
    best is the highest such moving mean so far, kept across stages; the first full window only sets it. With env_id, an
    evaluation is due every `interval` env steps while h > 0 (evaluate_if_due), `episodes` episodes of the seed's own."""

    def __init__(self, first: int, stages: int, window: int, tolerance: float, env_id: str | None = None, episodes: int = 0,
                 interval: int = 0, seed: int = 0):
        self.levels = [round(first * (1 - k / stages)) for k in range(stages + 1)]
        self.window, self.tolerance, self.interval, self.seed = window, tolerance, interval, seed
        self.stage, self.guide_steps, self.means, self.best = 0, self.levels[0], [], -np.inf
        self.envs = [make_env(env_id) for _ in range(episodes)] if env_id else []  # plain envs, reset with the seeds below

    def update(self, evaluation_mean: float):
        """After an evaluation of the combined policy, with its mean raw return: step h down if the rule says so."""
        self.means.append(evaluation_mean)
        if self.guide_steps == 0 or len(self.means) < self.window:
            return
        moving = float(np.mean(self.means[-self.window:]))
        if self.best > -np.inf and moving >= self.best - self.tolerance * abs(self.best):
            self.stage += 1
            self.guide_steps = self.levels[self.stage]
        self.best = max(self.best, moving)

    def evaluate_if_due(self, global_step: int, guide, policy, normalize) -> tuple | None:
        """(mean raw return, env steps) of the k-th evaluation of the combined policy once global_step reaches (k + 1) * interval
        while h > 0, and h stepped by the rule; else None. Its episode i's env seed is 2**32 * (seed + 1) + 4,000,000 + k *
        episodes + i: the run seed's own, above any run seed (< 2**32), training's (seed + i) and the student alone's (3,000,000 + ...)."""
        k = len(self.means)
        if not self.guide_steps or global_step < (k + 1) * self.interval:
            return None
        first = 2**32 * (self.seed + 1) + JSRL_EVAL_SEED_OFFSET + k * len(self.envs)
        combined, steps = evaluate_combined(self.envs, first, guide, policy, normalize, self.guide_steps)
        self.update(combined)
        return combined, steps


def evaluate_combined(envs: list, first_seed: int, guide, policy, normalize, guide_steps: int):
    """(mean raw return, env steps) of an evaluation of the combined policy, an episode in each env, env i reset with env seed
    first_seed + i: the guide's greedy action for the first guide_steps steps (on the raw observation), then the student's."""
    def act(obs, lengths, _):
        return np.where(lengths < guide_steps, guide(obs).argmax(-1), policy(normalize(obs)).argmax(-1))

    returns, lengths = run_episodes(envs, [first_seed + i for i in range(len(envs))], act)
    return float(returns.mean()), int(lengths.sum())
