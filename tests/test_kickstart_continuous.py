"""ppo_kickstart_continuous.py: the Gaussians' cross-entropy by hand against torch's, the method switched off as ppo_continuous.py's
run, and a distillation that moves the student's mean to the TD3 teacher's action."""

import numpy as np
import pytest
import torch

import ppo_continuous
import ppo_kickstart_continuous
from common.metrics import read_episodes
from tests.helpers import short_run, tiny_critic_teacher


def test_the_distillation_loss_is_the_cross_entropy_of_the_teachers_gaussian_to_the_students():
    torch.manual_seed(0)
    teacher, mean, log_std, teacher_std = torch.randn(5, 2), torch.randn(5, 2), torch.randn(2) * 0.3, torch.tensor([0.1, 0.4])
    p, q = torch.distributions.Normal(teacher, teacher_std), torch.distributions.Normal(mean, log_std.exp())
    expected = (torch.distributions.kl_divergence(p, q) + p.entropy()).sum(-1).mean()  # H(p, q) = KL(p || q) + H(p)
    got = ppo_kickstart_continuous.distillation_loss(teacher, teacher_std, mean, log_std.unsqueeze(-2))
    assert got.item() == pytest.approx(expected.item(), rel=1e-5)


def test_continuous_kickstarting_at_coefficient_zero_is_ppo_continuous_run_for_run_and_above_it_is_not(tmp_path):
    tiny_critic_teacher(tmp_path / "teacher.pt")
    base = ppo_continuous.main(short_run(ppo_continuous.Args, tmp_path, "base", seed=3, eval_interval=0, save_model=True))[0]
    runs = {c: ppo_kickstart_continuous.main(short_run(ppo_kickstart_continuous.Args, tmp_path, f"kick{c}", seed=3, eval_interval=0,
                                                       save_model=True, teacher=str(tmp_path / "teacher.pt"), kick_coef=c))[0]
            for c in (0.0, 1.0)}
    weights = {name: torch.load(f"{d}/agent.pt", weights_only=True)["state_dict"] for name, d in (("base", base), *runs.items())}
    assert np.array_equal(read_episodes(base)["return"], read_episodes(runs[0.0])["return"])
    assert all(torch.equal(weights["base"][k], weights[0.0][k]) for k in weights["base"])  # the update too, bit for bit
    assert not all(torch.equal(weights["base"][k], weights[1.0][k]) for k in weights["base"])


def lander_states(steps: int = 300) -> np.ndarray:
    """LunarLanderContinuous's raw observations along random actions, from env seed 0 (the states a student sees early)."""
    import gymnasium as gym

    env, rng, states = gym.make("LunarLanderContinuous-v3"), np.random.default_rng(0), []
    obs, _ = env.reset(seed=0)
    for _ in range(steps):
        states.append(obs)
        obs, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        if terminated or truncated:
            obs, _ = env.reset()
    return np.array(states, np.float32)


def test_continuous_kickstarting_moves_the_students_mean_to_the_teachers_action(tmp_path):
    teacher = tiny_critic_teacher(tmp_path / "teacher.pt")
    distance = {}
    for coef in (0.0, 20.0):
        run_dir = ppo_kickstart_continuous.main(short_run(
            ppo_kickstart_continuous.Args, tmp_path, f"kick{coef}", seed=3, teacher=str(tmp_path / "teacher.pt"), kick_coef=coef,
            kick_decay_fraction=10.0, update_epochs=4, total_timesteps=2048, learning_rate=3e-3, norm_obs=False, eval_interval=0,
            save_model=True))[0]
        student = torch.load(f"{run_dir}/agent.pt", weights_only=True)
        actor = ppo_continuous.Agent(8, 2).actor
        actor.load_state_dict(student["state_dict"])
        states = torch.from_numpy(lander_states())
        with torch.no_grad():  # LunarLanderContinuous's box is [-1, 1]: the teacher's action as it is
            distance[coef] = (actor(states) - teacher.actor(states)).abs().mean().item()
    assert distance[20.0] < 0.5 * distance[0.0], distance  # on states of the task: what it was trained on
