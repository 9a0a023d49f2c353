"""Environment factory shared by every script."""

import gymnasium as gym
import numpy as np

from common.cli import UserError


def make_env(env_id: str, capture_video: bool = False, video_dir: str = ""):
    """A thunk building one env; with capture_video the env records episodes to video_dir."""

    def thunk():
        if capture_video:
            env = gym.make(env_id, render_mode="rgb_array")
            env = gym.wrappers.RecordVideo(env, video_dir)
        else:
            env = gym.make(env_id)
        return env

    return thunk


def make_vector_env(env_id: str, num_envs: int = 1, capture_video: bool = False, video_dir: str = ""):
    """A SyncVectorEnv that resets a finished sub-env in the same step (AutoresetMode.SAME_STEP).

    Gymnasium's default (NEXT_STEP) spends one extra step on the reset, whose action is ignored and
    whose reward is 0; such a step must never enter a training batch. With SAME_STEP every step is a
    real transition: the returned observation of a finished sub-env is already the next episode's first,
    and the true last observation comes in info["final_obs"] (needed to bootstrap truncated episodes).
    RecordEpisodeStatistics wraps the raw env rewards, so info["episode"] is always the raw return.
    """
    try:
        gym.spec(env_id)
    except gym.error.Error as e:
        raise UserError(f"unknown environment {env_id!r} ({e})")
    envs = gym.vector.SyncVectorEnv(
        [make_env(env_id, capture_video and i == 0, video_dir) for i in range(num_envs)],
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )
    envs = gym.wrappers.vector.RecordEpisodeStatistics(envs)
    if not isinstance(envs.single_action_space, gym.spaces.Discrete):
        raise UserError(f"{env_id} has a {type(envs.single_action_space).__name__} action space; only Discrete is supported")
    return envs


def final_observations(info: dict, next_obs: np.ndarray) -> np.ndarray:
    """The true next observation of every sub-env: info["final_obs"] where an episode just ended."""
    if "_final_obs" not in info:
        return next_obs
    true_next = next_obs.copy()
    for i in np.flatnonzero(info["_final_obs"]):
        true_next[i] = info["final_obs"][i]
    return true_next


def finished_episodes(info: dict):
    """(index, raw return, length) of each sub-env whose episode ended this step."""
    if "_episode" not in info:
        return []
    stats = info["episode"]
    return [(int(i), float(stats["r"][i]), int(stats["l"][i])) for i in np.flatnonzero(info["_episode"])]
