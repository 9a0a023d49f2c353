"""The envs of the extras: MiniGrid as flat vectors (MiniGridFlat-*), MuJoCo; each refused in one line when its extra is missing."""

import copy
import os
import pickle

import numpy as np
import pytest

from common.env import MINIGRID_SUCCESS, IntDiscrete, SameStepEnvs, make_env
from tests.helpers import ROOT, run_script

# a script run with one module made unimportable, as on a machine without the extra
WITHOUT = "import sys, runpy; sys.modules[{module!r}] = None; sys.argv = {argv!r}; runpy.run_path({script!r}, run_name='__main__')"


def run_without(module: str, script: str, *argv):
    code = WITHOUT.format(module=module, argv=[script, *argv], script=os.path.join(ROOT, script))
    return run_script("-c", code)


def test_a_minigrid_observation_is_its_view_then_its_direction_and_the_reward_is_minigrids_own():
    pytest.importorskip("minigrid")
    import gymnasium as gym

    flat, plain = SameStepEnvs("MiniGridFlat-DoorKey-5x5-v0", 1), gym.make("MiniGrid-DoorKey-5x5-v0")
    obs, (raw, _) = flat.reset(seed=7), plain.reset(seed=7)
    rng, episodes, rewards = np.random.default_rng(0), [], []
    for _ in range(3000):
        assert obs.shape == (1, 151) and obs.dtype == np.float32
        assert np.array_equal(obs[0, :147], raw["image"].reshape(-1)) and np.array_equal(obs[0, 147:], np.eye(4)[raw["direction"]])
        action = int(rng.integers(7))
        obs, reward, terminated, truncated, _, ended = flat.step(np.array([action]))
        raw, raw_reward, raw_terminated, raw_truncated, _ = plain.step(action)
        assert reward[0] == np.float32(raw_reward) and terminated[0] == raw_terminated and truncated[0] == raw_truncated
        rewards.append(raw_reward)
        episodes += ended
        if raw_terminated or raw_truncated:
            raw, _ = plain.reset()
    successes = [ret for _, ret, _ in episodes if ret > 0]
    assert successes and len(successes) < len(episodes)  # random actions reach the goal sometimes, not always
    assert min(successes) >= 0.1 > MINIGRID_SUCCESS > 0 == max(ret for _, ret, _ in episodes if ret not in successes)
    assert gym.spec("MiniGridFlat-DoorKey-5x5-v0").reward_threshold == MINIGRID_SUCCESS


def test_the_flat_minigrid_view_is_minigrids_own_gen_obs_on_every_task():
    pytest.importorskip("minigrid")
    import gymnasium as gym
    from minigrid.core.world_object import Wall
    from minigrid.minigrid_env import MiniGridEnv

    from common.env import MINIGRID_TASKS, minigrid_view

    rng, seen = np.random.default_rng(0), {"carrying": 0, "open door": 0, "occluded": 0, "outside the grid": 0}
    for task, kwargs in [(task, {}) for task in MINIGRID_TASKS] + [("DoorKey-8x8-v0", dict(see_through_walls=True))]:
        env = gym.make(f"MiniGridFlat-{task}", **kwargs).unwrapped
        env.reset(seed=int(rng.integers(1000)))
        for _ in range(1000):
            ours, theirs = env.gen_obs(), MiniGridEnv.gen_obs(env)  # the patched method, MiniGrid's own
            assert np.array_equal(ours["image"], theirs["image"]) and ours["image"].dtype == theirs["image"].dtype
            assert (ours["direction"], ours["mission"]) == (theirs["direction"], theirs["mission"])
            seen["carrying"] += env.carrying is not None
            seen["open door"] += bool(((theirs["image"][..., 0] == 4) & (theirs["image"][..., 2] == 0)).any())
            seen["occluded"] += bool((theirs["image"][..., 0] == 0).any())
            top_x, _, bottom_x, _ = env.get_view_exts()
            seen["outside the grid"] += not (0 <= top_x and bottom_x <= env.width)
            action = int(rng.choice(7, p=[0.2, 0.2, 0.35, 0.15, 0.02, 0.08, 0.0]))  # forward and pick-up more often than random
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset(seed=int(rng.integers(1000)))
    assert min(seen.values()) > 0, seen  # the random walks met every case the view handles

    # a state the small tasks' walks never reach: walls either side of the agent hide its row's outer cells (process_vis' j > 0)
    env = gym.make("MiniGrid-Empty-16x16-v0").unwrapped
    env.reset(seed=0)
    env.see_through_walls, env.agent_pos, env.agent_dir = False, (8, 8), 3
    env.grid.set(7, 8, Wall())
    env.grid.set(9, 8, Wall())
    assert np.array_equal(minigrid_view(env)["image"], MiniGridEnv.gen_obs(env)["image"])
    assert list(minigrid_view(env)["image"][:, 6, 0]) == [0, 0, 2, 1, 2, 0, 0]  # unseen, wall, the agent's cell, wall, unseen

    # a copy of an env sees its own grid, and an env pickles
    flat = gym.make("MiniGridFlat-DoorKey-8x8-v0")
    flat.reset(seed=0)
    twin = copy.deepcopy(flat)
    for action in (1, 1, 2, 2, 0):
        twin.step(action)
    assert np.array_equal(twin.unwrapped.gen_obs()["image"], MiniGridEnv.gen_obs(twin.unwrapped)["image"])
    assert not np.array_equal(twin.unwrapped.gen_obs()["image"], flat.unwrapped.gen_obs()["image"])
    assert np.array_equal(pickle.loads(pickle.dumps(flat)).unwrapped.gen_obs()["image"], flat.unwrapped.gen_obs()["image"])


@pytest.mark.parametrize("script, env_id, module, extra", [
    ("ppo_baseline.py", "MiniGridFlat-DoorKey-5x5-v0", "minigrid", "minigrid"),
    ("train_teacher.py", "MiniGridFlat-DoorKey-5x5-v0", "minigrid", "minigrid"),
    ("ppo_continuous.py", "Hopper-v5", "mujoco", "mujoco"),
    ("train_teacher_td3.py", "HalfCheetah-v5", "mujoco", "mujoco")])
def test_an_env_whose_extra_is_missing_is_refused_in_one_line_naming_it(tmp_path, script, env_id, module, extra):
    result = run_without(module, script, "--env-id", env_id, "--runs-dir", str(tmp_path))
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr[-500:]
    lines = result.stderr.strip().splitlines()  # (train_teacher.py warns first that the env has no tuned preset)
    assert lines[-1] == f"error: {env_id} needs {'MiniGrid' if extra == 'minigrid' else 'MuJoCo'}: pip install -e .[{extra}]"
    assert all(line.startswith("warning: no tuned preset") for line in lines[:-1])
    assert not os.listdir(tmp_path)


@pytest.mark.parametrize("env_id, module", [("MiniGridFlat-DoorKey-5x5-v0", "minigrid"), ("Hopper-v5", "mujoco")])
def test_the_extras_envs_run_in_a_training_script(tmp_path, env_id, module):
    pytest.importorskip(module)
    script = "ppo_baseline.py" if module == "minigrid" else "ppo_continuous.py"
    result = run_script(script, "--env-id", env_id, "--total-timesteps", "512", "--num-steps", "256", "--eval-interval", "512",
                        "--eval-episodes", "2", "--runs-dir", str(tmp_path), "--run-name", "r", "--progress-interval", "1e9")
    assert result.returncode == 0, result.stderr[-800:]
    assert os.path.exists(tmp_path / "r" / "eval.csv")


def test_another_missing_package_is_refused_in_one_line_in_gymnasiums_words(tmp_path):
    """Box2D missing: one line with gymnasium's own reason, not a hint at this project's MuJoCo extra."""
    result = run_without("Box2D", "ppo_baseline.py", "--env-id", "LunarLander-v3", "--runs-dir", str(tmp_path))
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: LunarLander-v3: ") and "Box2D" in lines[0]
    assert "mujoco" not in lines[0].lower() and not os.listdir(tmp_path)


@pytest.mark.parametrize("n, start, dtype", [(4, 0, np.int64), (3, -1, np.int64), (5, 2, np.int32), (2, 0, np.int8)])
def test_int_discrete_answers_contains_as_gymnasiums_discrete_does(n, start, dtype):
    import gymnasium as gym

    theirs = gym.spaces.Discrete(n, start=start, dtype=dtype)
    ours = IntDiscrete(theirs)
    values = [*range(-300, 300), 2**31, 2**63, -2**63 - 1, True, False, np.int64(1), np.int8(-1), np.array(2), 1.0, None, "1"]
    assert [ours.contains(x) for x in values] == [theirs.contains(x) for x in values]
    assert ours == theirs


def test_make_env_gives_lunar_lander_the_fast_discrete_space_and_the_same_episodes():
    import gymnasium as gym

    ours, theirs = make_env("LunarLander-v3"), gym.make("LunarLander-v3")
    assert type(ours.action_space) is IntDiscrete
    assert type(make_env("LunarLander-v3", int_discrete=False).action_space) is gym.spaces.Discrete  # a peer library's
    for env in (ours, theirs):
        env.action_space.seed(3)
    actions = [int(ours.action_space.sample()) for _ in range(200)]
    assert actions == [int(theirs.action_space.sample()) for _ in range(200)]
    observations = []
    for env in (ours, theirs):
        obs, _ = env.reset(seed=5)
        steps = [obs]
        for action in actions:
            obs, _, terminated, truncated, _ = env.step(action)
            steps.append(obs)
            if terminated or truncated:
                break
        observations.append(np.stack(steps))
    assert np.array_equal(*observations)
