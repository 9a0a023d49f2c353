"""Continuous actions: the Gaussian policy's formulas, clipping outside the log-prob, truncation, and whole runs."""

import numpy as np
import pytest
import torch

from common.env import SameStepEnvs
from common.evaluate import read_evaluations
from common.metrics import read_episodes
from common.networks import NumpyMLP
from tests.helpers import EchoEnv, continuous_scripts, ppo_scripts, run_in_process, short_run  # noqa: F401  (registers Echo-v0)

import ppo_baseline
import ppo_continuous


def test_the_gaussian_log_prob_and_entropy_are_torch_normals():
    torch.manual_seed(0)
    agent = ppo_continuous.Agent(3, 2, hidden_size=8)
    with torch.no_grad():
        agent.log_std.copy_(torch.tensor([0.3, -0.7]))
    obs, actions = torch.randn(5, 3), 3 * torch.randn(5, 2)
    log_prob, entropy = agent.log_prob_and_entropy(obs, actions)
    normal = torch.distributions.Normal(agent.actor(obs), agent.log_std.exp())
    torch.testing.assert_close(log_prob, normal.log_prob(actions).sum(-1))
    torch.testing.assert_close(entropy, normal.entropy().sum(-1))


def echo_rollout(log_std_init: float, num_steps: int = 12, seed: int = 0):
    torch.manual_seed(seed)
    envs = SameStepEnvs("Echo-v0", 1, continuous=True)
    agent = ppo_continuous.Agent(envs.obs_dim, 2, hidden_size=8, log_std_init=log_std_init)
    first = envs.reset(seed=seed)
    rollout, next_obs = ppo_continuous.collect_rollout(envs, NumpyMLP(agent.actor), agent.log_std.detach().exp().numpy(),
                                                       np.random.default_rng(seed), first, num_steps)
    return agent, rollout, next_obs


def test_actions_are_clipped_when_sent_to_the_env_and_never_inside_the_log_prob():
    agent, rollout, _ = echo_rollout(log_std_init=1.5)  # std 4.5 against bounds of 1: most draws fall outside
    actions = rollout["actions"][:, 0]
    assert (np.abs(actions) > 1).mean() > 0.5
    received = np.clip(actions, -1, 1)
    np.testing.assert_allclose(rollout["rewards"][:, 0], received.sum(-1), rtol=1e-6)  # the env got the clipped action
    echoed = np.where(rollout["truncated"][:, :, None], rollout["final_obs"], np.roll(rollout["obs"], -1, axis=0))[:-1, 0, 1:]
    np.testing.assert_allclose(echoed, received[:-1], rtol=1e-6)
    # the log-prob is of the action as drawn: a Normal's, not that of the clipped action
    obs = torch.from_numpy(rollout["obs"][:, 0])
    log_prob, _ = agent.log_prob_and_entropy(obs, torch.from_numpy(actions))
    with torch.no_grad():
        normal = torch.distributions.Normal(agent.actor(obs), agent.log_std.exp())
        torch.testing.assert_close(log_prob.detach(), normal.log_prob(torch.from_numpy(actions)).sum(-1))
        assert not torch.allclose(log_prob, normal.log_prob(torch.from_numpy(received)).sum(-1))


def test_a_truncated_continuous_episode_bootstraps_from_its_true_last_observation():
    agent, rollout, next_obs = echo_rollout(log_std_init=-1.0)
    truncated = np.flatnonzero(rollout["truncated"][:, 0])
    assert list(truncated) == [3, 7, 11] and not rollout["terminated"].any()  # the time limit, at t = 4
    for t in truncated:
        assert rollout["final_obs"][t, 0, 0] == 4 and (t + 1 == len(rollout["obs"]) or rollout["obs"][t + 1, 0, 0] == 0)
    values, next_values = ppo_continuous.next_state_values(agent, rollout, next_obs)
    with torch.no_grad():
        expected = agent.get_value(torch.from_numpy(rollout["final_obs"][truncated, 0])).numpy()
    np.testing.assert_allclose(next_values[truncated, 0], expected, rtol=1e-6)
    np.testing.assert_allclose(next_values[:2, 0], values[1:3, 0], rtol=1e-6)  # within an episode: the next state's value
    assert [e[2] for e in rollout["episodes"]] == pytest.approx([rollout["rewards"][t - 3: t + 1, 0].sum() for t in truncated])


@pytest.mark.parametrize("script", continuous_scripts())
def test_a_short_continuous_run_logs_raw_returns_and_evaluates_the_student(tmp_path, script):
    import importlib

    module = importlib.import_module(script[: -len(".py")])
    run_dir = module.main(short_run(module.Args, tmp_path, "run", eval_interval=512, eval_episodes=2, save_model=True))
    episodes, evaluations = read_episodes(run_dir), read_evaluations(run_dir)
    assert len(episodes["return"]) > 0 and np.isfinite(episodes["return"]).all()
    assert sorted(evaluations) == [512, 1024] and all(len(v) == 2 for v in evaluations.values())
    payload = torch.load(f"{run_dir}/agent.pt", weights_only=True)
    assert payload["meta"]["action_space"] == "continuous" and len(payload["meta"]["log_std"]) == 2


def test_each_kind_of_script_refuses_the_other_kind_of_env_in_one_line(capsys):
    code, err = run_in_process(ppo_baseline, ["--env-id", "LunarLanderContinuous-v3"], capsys)
    assert code == 2 and "not a discrete one: use a continuous script" in err and len(err.strip().splitlines()) == 1
    code, err = run_in_process(ppo_continuous, ["--env-id", "LunarLander-v3"], capsys)
    assert code == 2 and "not a vector of continuous actions" in err and len(err.strip().splitlines()) == 1


def test_the_continuous_scripts_are_not_among_the_discrete_ones():
    assert "ppo_continuous.py" in continuous_scripts() and not set(continuous_scripts()) & set(ppo_scripts())
