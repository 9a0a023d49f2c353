"""Continuous actions: the Gaussian policy's formulas, clipping outside the log-prob, truncation, and whole runs."""

import numpy as np
import pytest
import torch

from common.env import SameStepEnvs
from common.evaluate import read_evaluations
from common.metrics import read_episodes
from common.networks import NumpyMLP
from tests.helpers import EchoEnv, continuous_scripts, ppo_scripts, run_in_process, short_run, tiny_critic_teacher  # noqa: F401

import ppo_baseline
import ppo_continuous
import ppo_prm_continuous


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
    teacher = {}
    if hasattr(module.Args, "teacher"):
        tiny_critic_teacher(tmp_path / "teacher.pt")
        teacher = dict(teacher=str(tmp_path / "teacher.pt"))
    if hasattr(module.Args, "bc_episodes"):  # none: the teacher's 20 would spend the budget (tests/test_bc.py tests the clone)
        teacher.update(bc_episodes=0)
    run_dir = module.main(short_run(module.Args, tmp_path, "run", eval_interval=512, eval_episodes=2, save_model=True, **teacher))[0]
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


class HandBuiltTeacher(torch.nn.Module):
    """mu(s) = 0.5 in each dimension; Q1(s, a) = -sum (a - 0.5)^2 and Q2 = Q1 + 1, so min(Q1, Q2) = Q1."""

    def actor(self, obs):
        return torch.full((len(obs), 2), 0.5)

    def critic(self, obs, action):
        q1 = -((action - 0.5) ** 2).sum(-1)
        return q1, q1 + 1.0

    def forward(self, obs):
        return torch.minimum(*self.critic(obs, self.actor(obs)))


def test_the_continuous_regret_on_a_hand_built_critic():
    low, high = np.array([-1.0, -1.0], np.float32), np.array([1.0, 1.0], np.float32)
    obs = np.zeros((4, 3), np.float32)
    env_actions = np.array([[0.5, 0.5], [1.0, 0.5], [-1.0, 0.0], [0.5, 0.25]], np.float32)  # as the env received them
    q_teacher, q_taken = ppo_prm_continuous.teacher_values(HandBuiltTeacher(), obs, env_actions, low, high)
    np.testing.assert_allclose(q_teacher, 0.0)
    regret = ppo_prm_continuous.continuous_regret(q_teacher, q_taken)
    np.testing.assert_allclose(regret, [0.0, 0.25, 2.25 + 0.25, 0.0625], rtol=1e-6)
    # never negative, and 0 where the action is worth at least the teacher's: here Q(s, a) above Q(s, mu(s))
    assert ppo_prm_continuous.continuous_regret(np.array([1.0, 2.0]), np.array([3.0, 2.0])).tolist() == [0.0, 0.0]
    # a box other than [-1, 1]: the critic sees the action scaled to [-1, 1]; 1.5 in [0, 2] is 0.5 there
    _, q_scaled = ppo_prm_continuous.teacher_values(HandBuiltTeacher(), obs[:1], np.array([[1.5, 1.5]], np.float32),
                                                    np.zeros(2, np.float32), np.full(2, 2.0, np.float32))
    np.testing.assert_allclose(q_scaled, 0.0, atol=1e-6)


def test_score_none_is_ppo_continuous_run_for_run(tmp_path):
    base = ppo_continuous.main(short_run(ppo_continuous.Args, tmp_path, "base", eval_interval=0, save_model=True))[0]
    none = ppo_prm_continuous.main(short_run(ppo_prm_continuous.Args, tmp_path, "none", eval_interval=0, save_model=True, score="none"))[0]
    a, b = read_episodes(base), read_episodes(none)
    assert np.array_equal(a["return"], b["return"]) and np.array_equal(a["global_step"], b["global_step"])
    wa, wb = (torch.load(f"{d}/agent.pt", weights_only=True)["state_dict"] for d in (base, none))
    assert all(torch.equal(wa[k], wb[k]) for k in wa)


@pytest.mark.parametrize("score", ["regret", "pbrs"])
def test_the_scores_shape_the_reward_and_leave_the_raw_return_raw(tmp_path, score):
    tiny_critic_teacher(tmp_path / "teacher.pt")
    base = read_episodes(ppo_continuous.main(short_run(ppo_continuous.Args, tmp_path, "base", eval_interval=0, total_timesteps=512))[0])
    run = read_episodes(ppo_prm_continuous.main(short_run(ppo_prm_continuous.Args, tmp_path, score, eval_interval=0, total_timesteps=512,
                                                          score=score, alpha=5.0, teacher=str(tmp_path / "teacher.pt")))[0])
    # one rollout, collected before any update: the same episodes, raw, and a shaped return apart
    assert np.array_equal(base["return"], run["return"]) and len(run["return"]) > 0
    assert not np.allclose(run["return"], run["shaped_return"])


def test_a_dqn_teacher_is_refused_by_the_continuous_prm_in_one_line(capsys):
    code, err = run_in_process(ppo_prm_continuous, ["--teacher", "teachers/LunarLander-v3.pt"], capsys)
    assert code == 2 and "is a DQN teacher (discrete actions), not a TD3 critic teacher" in err and len(err.strip().splitlines()) == 1
