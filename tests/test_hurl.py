"""ppo_hurl.py: HuRL's lambda schedule and its reshaped reward and discount, checked by hand on Counter-v0."""

import numpy as np
import pytest
import torch

import ppo_baseline
import ppo_hurl
from common.metrics import read_episodes
from common.teacher import QNetwork, save_teacher
from tests.helpers import CounterEnv, short_run, tiny_teacher  # noqa: F401  (CounterEnv registers Counter-v0)


def test_lambda_rises_from_lambda0_to_one_along_hurl_tanh_schedule():
    lambdas = [ppo_hurl.hurl_lambda(0.5, done, 10) for done in range(12)]
    assert lambdas[0] == 0.5 and lambdas[9] == pytest.approx(1.0) and lambdas[11] == 1.0
    assert all(a < b for a, b in zip(lambdas[:9], lambdas[1:10]))  # strictly up until the schedule ends
    assert lambdas[3] == pytest.approx(0.5 + 0.5 * np.tanh(3 / 9 * np.arctanh(0.99)) / 0.99)  # TanhLS by hand
    assert all(ppo_hurl.hurl_lambda(1.0, done, 10) == 1.0 for done in range(12))  # lambda0 = 1: the plain task throughout
    assert ppo_hurl.hurl_lambda(0.5, 5, 1e6) == pytest.approx(0.5, abs=1e-5)  # a long schedule: about lambda0 all run


def step_teacher(path):
    """A teacher on Counter-v0's obs [t, episode] with Q(s, a) = t for both actions, so h(s) = max_a Q(s, a) = t."""
    q = QNetwork(2, 2, (1,))
    with torch.no_grad():
        for layer in q.net:
            if isinstance(layer, torch.nn.Linear):
                layer.bias.zero_()
                layer.weight.zero_()
                layer.weight[:, 0] = 1.0
    save_teacher(str(path), q, dict(env_id="Counter-v0", obs_dim=2, n_actions=2, hidden_sizes=[1], total_timesteps=0, seed=0))


def test_reward_gets_one_minus_lambda_gamma_h_of_the_next_state_zero_after_termination_and_the_discount_is_lambda_gamma(
        tmp_path, monkeypatch):
    step_teacher(tmp_path / "t.pt")
    gammas = []

    def recording_gae(rewards, values, next_values, dones, gamma, gae_lambda):
        gammas.append(gamma)
        return ppo_baseline.compute_gae(rewards, values, next_values, dones, gamma, gae_lambda)

    monkeypatch.setattr(ppo_hurl, "compute_gae", recording_gae)
    args = short_run(ppo_hurl.Args, tmp_path, "hurl", env_id="Counter-v0", teacher=str(tmp_path / "t.pt"), hurl_lambda0=0.5,
                     hurl_schedule_fraction=1e6, total_timesteps=16, num_steps=16, minibatch_size=16, eval_interval=0)
    episodes = read_episodes(ppo_hurl.main(args)[0])
    c = (1 - 0.5) * 0.99  # (1 - lambda) gamma at the first update
    # episode 0 is truncated at t = 5: h of every next state counts, the final one's too; episode 1 terminates at t = 3: h = 0 there
    assert episodes["return"][:2].tolist() == [5.0, 3.0]
    np.testing.assert_allclose(episodes["shaped_return"][:2], [5 + c * (1 + 2 + 3 + 4 + 5), 3 + c * (1 + 2)], rtol=1e-6)
    assert gammas == [0.5 * 0.99]


def test_a_lambda0_below_one_changes_the_run(tmp_path):
    teacher = tmp_path / "teacher.pt"
    tiny_teacher(teacher)
    runs = {lam: read_episodes(ppo_hurl.main(short_run(ppo_hurl.Args, tmp_path, f"hurl{lam}", seed=3, teacher=str(teacher),
                                                       hurl_lambda0=lam, eval_interval=0))[0]) for lam in (1.0, 0.5)}
    assert np.array_equal(runs[1.0]["return"][:3], runs[0.5]["return"][:3])  # the first rollout is the same policy's
    assert not np.array_equal(runs[1.0]["return"], runs[0.5]["return"])  # the update that follows is not


def test_continuous_hurl_at_lambda0_one_is_ppo_continuous_run_for_run_and_below_one_is_not(tmp_path):
    import ppo_continuous
    import ppo_hurl_continuous
    from tests.helpers import tiny_critic_teacher

    tiny_critic_teacher(tmp_path / "teacher.pt")
    base = ppo_continuous.main(short_run(ppo_continuous.Args, tmp_path, "base", eval_interval=0, save_model=True))[0]
    runs = {lam: ppo_hurl_continuous.main(short_run(ppo_hurl_continuous.Args, tmp_path, f"hurl{lam}", eval_interval=0, save_model=True,
                                                    teacher=str(tmp_path / "teacher.pt"), hurl_lambda0=lam))[0] for lam in (1.0, 0.5)}
    weights = {name: torch.load(f"{d}/agent.pt", weights_only=True)["state_dict"] for name, d in (("base", base), *runs.items())}
    assert np.array_equal(read_episodes(base)["return"], read_episodes(runs[1.0])["return"])
    assert all(torch.equal(weights["base"][k], weights[1.0][k]) for k in weights["base"])  # the update too, bit for bit
    assert not all(torch.equal(weights["base"][k], weights[0.5][k]) for k in weights["base"])
    shaped = read_episodes(runs[0.5])
    assert not np.allclose(shaped["return"], shaped["shaped_return"])  # the learner's reward is reshaped, the logged one raw
