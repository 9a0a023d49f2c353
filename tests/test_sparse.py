"""Sparse and delayed rewards: --reward-mode delayed, the teacher presets, the teacher per env and the sparse suite's grid."""

import os

import numpy as np
import pytest
import torch

import ppo_baseline
import train_teacher
from common.env import SameStepEnvs
from common.metrics import read_episodes
from common.networks import NumpyMLP
from tests.helpers import ppo_scripts, run_in_process, script_modules  # importing helpers registers Counter-v0


def step_through(env_id: str, reward_mode: str, steps: int, seed: int = 3):
    """(rewards, terminated, truncated, episodes) of steps fixed-seed random actions."""
    envs = SameStepEnvs(env_id, 2, reward_mode)
    envs.reset(seed=seed)
    actions = np.random.default_rng(seed).integers(0, envs.single_action_space.n, (steps, 2))
    out = [envs.step(a) for a in actions]
    envs.close()
    rewards, terminated, truncated = (np.stack([o[i] for o in out]) for i in (1, 2, 3))
    return rewards, terminated, truncated, [[(t, *e) for e in o[5]] for t, o in enumerate(out)]


@pytest.mark.parametrize("env_id", ["Counter-v0", "CartPole-v1", "LunarLander-v3"])
def test_delayed_rewards_pay_each_episode_sum_at_its_last_step_and_leave_raw_returns_alone(env_id):
    dense, terminated, truncated, dense_episodes = step_through(env_id, "dense", 600)
    delayed, terminated_d, truncated_d, delayed_episodes = step_through(env_id, "delayed", 600)
    assert dense_episodes == delayed_episodes  # the same episodes, raw returns and lengths
    # a truncation is a termination for the learner: the episode's payment is made, nothing follows to bootstrap
    assert (terminated_d == (terminated | truncated)).all() and (truncated == truncated_d).all()
    ended = terminated | truncated
    assert (delayed[~ended] == 0).all()  # nothing is paid before an episode's last step
    for env in range(2):
        starts = np.concatenate([[0], np.nonzero(ended[:, env])[0][:-1] + 1])
        for start, end in zip(starts, np.nonzero(ended[:, env])[0]):
            # the episode's summed reward, paid at its last step; float32 as any reward is
            assert delayed[end, env] == pytest.approx(dense[start:end + 1, env].sum(dtype=np.float64), rel=1e-6, abs=1e-4)
    raw = {(t, i): r for t, ep in enumerate(dense_episodes) for _, i, r, _ in ep}
    for (t, i), raw_return in raw.items():
        assert delayed[t, i] == np.float32(raw_return)
    assert ended.sum() >= 4


def test_a_truncated_episode_is_paid_at_its_truncation_which_ends_it_for_the_learner():
    # Counter-v0: odd episodes terminate at t = 3, even ones are truncated at t = 5, reward 1 a step
    rewards, terminated, truncated, _ = step_through("Counter-v0", "delayed", 8)
    np.testing.assert_array_equal(rewards[:, 0], [0, 0, 0, 0, 5, 0, 0, 3])
    assert truncated[4, 0] and terminated[4, 0] and terminated[7, 0]  # no value is bootstrapped after the payment
    _, dense_terminated, dense_truncated, _ = step_through("Counter-v0", "dense", 8)
    assert dense_truncated[4, 0] and not dense_terminated[4, 0]  # dense: the time limit is no termination


def test_mountain_car_truncation_pays_minus_200_at_step_200():
    rewards, terminated, truncated, episodes = step_through("MountainCar-v0", "delayed", 200)
    assert truncated[199].all() and terminated[199].all() and not terminated[:199].any()  # no goal this early; paid, it ends
    assert (rewards[:199] == 0).all() and (rewards[199] == -200).all()
    assert [r for _, _, r, _ in episodes[199]] == [-200.0, -200.0]


def test_the_first_rollout_is_the_same_in_both_modes_but_the_learner_rewards_differ():
    torch.manual_seed(0)
    agent = ppo_baseline.Agent(8, 4)
    rollouts = {}
    for mode in ("dense", "delayed"):
        envs = SameStepEnvs("LunarLander-v3", 1, mode)
        rollouts[mode], _ = ppo_baseline.collect_rollout(envs, NumpyMLP(agent.actor), np.random.default_rng(1), envs.reset(seed=1), 512)
        envs.close()
    dense, delayed = rollouts["dense"], rollouts["delayed"]
    assert dense["episodes"] == delayed["episodes"] and len(dense["episodes"]) >= 2
    np.testing.assert_array_equal(dense["actions"], delayed["actions"])
    assert not np.array_equal(dense["rewards"], delayed["rewards"])


@pytest.mark.parametrize("script", ppo_scripts())
def test_every_ppo_script_logs_the_same_raw_returns_in_both_modes_and_learns_from_different_rewards(script, tmp_path, capsys):
    module = dict(zip(ppo_scripts(), script_modules()))[script]
    bc = ["--bc-episodes", "2"] if "bc_episodes" in module.Args.__dataclass_fields__ else []  # 20 of the teacher's would spend it all
    weights = {}
    for mode in ("dense", "delayed"):
        code, err = run_in_process(module, ["--seed", "3", "--total-timesteps", "2048", "--update-epochs", "1", "--eval-interval", "0",
                                            "--reward-mode", mode, "--save-model", "--runs-dir", str(tmp_path), "--run-name", mode,
                                            "--progress-interval", "1e9", *bc], capsys)
        assert code == 0, err
        weights[mode] = torch.load(tmp_path / mode / "agent.pt", weights_only=True)["state_dict"]
    dense, delayed = read_episodes(str(tmp_path / "dense")), read_episodes(str(tmp_path / "delayed"))
    assert len(dense["return"]) >= 2
    np.testing.assert_array_equal(dense["return"], delayed["return"])  # the first rollout: raw returns unchanged
    assert any(not torch.equal(weights["dense"][k], weights["delayed"][k]) for k in weights["dense"])  # the update saw other rewards


def test_reward_mode_is_a_fixed_choice(capsys):
    code, err = run_in_process(ppo_baseline, ["--reward-mode", "sparse"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "sparse" in err


def test_the_default_teacher_follows_env_id_and_a_missing_one_says_how_to_train_it(capsys):
    import ppo_prm

    code, err = run_in_process(ppo_prm, ["--env-id", "CartPole-v1", "--total-timesteps", "64"], capsys)
    assert code == 2
    assert err.strip() == ("error: no teacher for CartPole-v1 (looked for teachers/CartPole-v1.pt): train one with "
                           "`python train_teacher.py --env-id CartPole-v1 --save-path teachers/CartPole-v1.pt`")


@pytest.mark.parametrize("env_id", ["MountainCar-v0", "Acrobot-v1"])
def test_ppo_prm_finds_the_shipped_teacher_of_its_env(env_id, tmp_path, capsys):
    import json

    import ppo_prm

    code, err = run_in_process(ppo_prm, ["--env-id", env_id, "--total-timesteps", "256", "--num-steps", "256", "--update-epochs", "1",
                                         "--eval-interval", "0", "--runs-dir", str(tmp_path), "--run-name", "r"], capsys)
    assert code == 0, err
    with open(tmp_path / "r" / "summary.json") as f:
        assert json.load(f)["args"]["teacher"].endswith(os.path.join("teachers", f"{env_id}.pt"))


def test_teacher_presets_are_the_flags_defaults_and_an_explicit_flag_wins(capsys):
    car = train_teacher.parse_with_preset(["--env-id", "MountainCar-v0"])
    assert (car.total_timesteps, car.learning_rate, car.gamma, car.train_frequency, car.gradient_steps) == (120_000, 4e-3, 0.98, 16, 8)
    assert train_teacher.parse_with_preset(["--env-id=Acrobot-v1"]).total_timesteps == 100_000
    mine = train_teacher.parse_with_preset(["--env-id", "MountainCar-v0", "--learning-rate", "1e-3"])
    assert mine.learning_rate == 1e-3 and mine.buffer_size == 10_000
    lander = train_teacher.parse_with_preset([])
    assert lander == train_teacher.Args() and lander.total_timesteps == 500_000  # the shipped teacher's settings, as they were
    capsys.readouterr()
    other = train_teacher.parse_with_preset(["--env-id", "Pendulum-v1"])
    assert other.learning_rate == train_teacher.Args().learning_rate and "no tuned preset for Pendulum-v1" in capsys.readouterr().err
    for env_id, preset in train_teacher.PRESETS.items():  # every preset names real flags
        assert set(preset) <= set(vars(train_teacher.Args())), env_id
