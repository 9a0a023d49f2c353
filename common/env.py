"""Environment factory shared by every script."""

import gymnasium as gym
import numpy as np

from common.cli import UserError


class SameStepEnvs:
    """num_envs copies of an env stepped in turn; an episode that ends is reset in that same step.

    The action space is discrete, or with continuous=True a vector in a box; a continuous action is clipped to
    the box's bounds as it is sent to the env, and the caller keeps the unclipped one (its log-prob is of that).

    This is what Gymnasium's SyncVectorEnv does with AutoresetMode.SAME_STEP: every step is a real
    transition, and the true last observation of an episode is handed over apart, to bootstrap a
    truncated one. (Gymnasium's default, NEXT_STEP, spends one extra step on each reset, whose action
    is ignored and whose reward is 0; such a step must never enter a training batch.) Done here in a
    plain loop because the vector env and its statistics wrapper cost ~24 us a step, almost as much as
    LunarLander's own physics, and a tenth of a whole PPO step. Returns are summed from the env's own
    rewards, so the episodes reported are always raw returns.

    reward_mode "delayed" turns the env's reward into a delayed one, for the learner only: each episode's
    summed reward is paid at its last step (termination or truncation) and 0 before. The episodes listed
    carry the raw return in either mode.
    """

    def __init__(self, env_id: str, num_envs: int = 1, reward_mode: str = "dense", continuous: bool = False):
        try:
            gym.spec(env_id)
        except gym.error.Error as e:
            raise UserError(f"unknown environment {env_id!r} ({e})")
        if reward_mode not in ("dense", "delayed"):
            raise UserError(f"reward mode must be dense or delayed, not {reward_mode!r}")
        self.env_id, self.delayed = env_id, reward_mode == "delayed"
        self.envs = [gym.make(env_id) for _ in range(num_envs)]
        self.num_envs = num_envs
        self.single_observation_space = self.envs[0].observation_space
        self.single_action_space = self.envs[0].action_space
        space = self.single_action_space
        if continuous and not (isinstance(space, gym.spaces.Box) and len(space.shape) == 1):
            raise UserError(f"{env_id} has a {type(space).__name__} action space, not a vector of continuous actions: use a discrete script "
                            "(ppo_baseline.py, ppo_prm.py, ...)")
        if not continuous and not isinstance(space, gym.spaces.Discrete):
            raise UserError(f"{env_id} has a {type(space).__name__} action space, not a discrete one: use a continuous script "
                            "(ppo_continuous.py, ...)")
        self.continuous = continuous
        if continuous:  # an action is clipped to the bounds here, as it is sent to the env: the learner keeps the one it drew
            self.low, self.high = space.low, space.high
        self.obs_dim = int(np.prod(self.single_observation_space.shape))
        self.returns, self.lengths = np.zeros(num_envs), np.zeros(num_envs, np.int64)

    def record_video(self, video_dir: str):
        """Record the first env's episodes to video_dir (call before reset)."""
        self.envs[0].close()
        self.envs[0] = gym.wrappers.RecordVideo(gym.make(self.env_id, render_mode="rgb_array"), video_dir)

    def reset(self, seed: int | None = None) -> np.ndarray:
        """First observations, shape (num_envs, obs_dim); env i is seeded with seed + i."""
        self.returns[:], self.lengths[:] = 0.0, 0
        return np.stack([env.reset(seed=None if seed is None else seed + i)[0] for i, env in enumerate(self.envs)]).astype(np.float32)

    def step(self, actions: np.ndarray):
        """(next_obs, rewards, terminated, truncated, final_obs, episodes).

        next_obs of an env whose episode just ended is already the next episode's first observation;
        final_obs is then the true next observation of every env (None when no episode ended), and
        episodes lists (env index, raw return, length) of each episode that ended. rewards are the
        learner's: the env's own, or in delayed mode the episode's raw return at its last step, else 0.
        """
        n = self.num_envs
        next_obs = np.empty((n, self.obs_dim), np.float32)
        rewards, terminated, truncated = np.empty(n, np.float32), np.empty(n, bool), np.empty(n, bool)
        last_obs, episodes = {}, []
        for i, env in enumerate(self.envs):
            action = np.clip(actions[i], self.low, self.high) if self.continuous else int(actions[i])
            obs, reward, terminated[i], truncated[i], _ = env.step(action)
            self.returns[i] += reward
            self.lengths[i] += 1
            ended_here = terminated[i] or truncated[i]
            rewards[i] = (self.returns[i] if ended_here else 0.0) if self.delayed else reward
            if ended_here:
                last_obs[i] = obs
                episodes.append((i, float(self.returns[i]), int(self.lengths[i])))
                self.returns[i], self.lengths[i] = 0.0, 0
                obs, _ = env.reset()
            next_obs[i] = obs
        final_obs = None
        if last_obs:
            final_obs = next_obs.copy()
            for i, obs in last_obs.items():
                final_obs[i] = obs
        return next_obs, rewards, terminated, truncated, final_obs, episodes

    def close(self):
        for env in self.envs:
            env.close()
