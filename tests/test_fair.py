"""The fair-comparison machinery: normalisation as env transforms with CleanRL's semantics, the reward scale, the student
scored deterministically and sampled on held-out start states, a saved agent evaluated as it acted, JSRL's combined-policy
evaluation, and the continuous regret's options."""

import gymnasium as gym
import numpy as np
import pytest
import torch

import ppo_baseline
import ppo_continuous
import ppo_jsrl
import ppo_prm_continuous
from common import jump_start
from common.env import NormalizeObservation, RewardNormalizer, SameStepEnvs
from common.evaluate import EVAL_FILE, PERIODIC_EVAL_SEED_OFFSET, read_evaluations
from common.metrics import read_episodes, read_updates
from tests.helpers import run_script, short_run, tiny_critic_teacher, tiny_teacher


def test_observation_normalisation_is_gymnasiums_per_env_wrapper_then_a_clip_at_10():
    envs = NormalizeObservation(SameStepEnvs("CartPole-v1", 1))
    reference = gym.wrappers.NormalizeObservation(gym.make("CartPole-v1"))
    ours, theirs = [envs.reset(seed=3)[0]], [reference.reset(seed=3)[0]]
    actions = np.random.default_rng(0).integers(0, 2, 300)
    for action in actions:
        next_obs, _, terminated, truncated, final_obs, _ = envs.step(np.array([action]))
        obs, _, term, trunc, _ = reference.step(int(action))
        ours.append(final_obs[0] if final_obs is not None else next_obs[0])
        theirs.append(obs)
        if term or trunc:
            ours.append(next_obs[0])
            theirs.append(reference.reset()[0])
    # gymnasium keeps its statistics in float32, ours in float64: equal to float32 precision, then clipped at 10
    np.testing.assert_allclose(np.array(ours), np.clip(np.array(theirs), -10, 10), rtol=1e-4, atol=1e-4)
    assert envs.raw_obs.shape == (1, 4) and not np.allclose(envs.raw_obs, envs.normalize(envs.raw_obs))


def test_a_one_row_update_and_the_clip_are_numpys_mean_var_and_clip_to_the_bit():
    """RunningMeanStd skips numpy's mean and var for one row (a seed's one env, each step), and observations and actions are
    clipped by max and min: the statistics, observations and actions are those numpy's own mean, var and clip give, bit for
    bit, so runs are unchanged."""
    from common.env import RunningMeanStd, clip

    def numpy_update(rms, batch):  # the general update, numpy's mean and var of the batch (the code before the one-row path)
        mean, var, n = batch.mean(0), batch.var(0), len(batch)
        delta, total = mean - rms.mean, rms.count + n
        rms.mean, rms.var = rms.mean + delta * n / total, (rms.var * rms.count + var * n + np.square(delta) * rms.count * n / total) / total
        rms.count = total

    def same(a, b):  # value, sign of zero, NaN and dtype alike
        return type(a) is type(b) and np.asarray(a).dtype == np.asarray(b).dtype and np.asarray(a).tobytes() == np.asarray(b).tobytes()

    rng = np.random.default_rng(0)
    for shape, dtype, bad in (((5,), np.float32, None), ((5,), np.float64, None), ((), np.float64, None),  # either dtype; a reward sum
                              ((5,), np.float32, [np.inf, -np.inf, np.nan, -0.0, 1.0]), ((), np.float64, [np.inf])):  # non-finite rows
        ours, reference = RunningMeanStd(shape), RunningMeanStd(shape)
        for t in range(300):
            batch = (rng.standard_normal((1 if t % 7 else 3, *shape)) * 30 + 5).astype(dtype)
            if bad is not None and t == 200:
                batch = np.array([bad[0] if shape == () else bad], dtype)
            with np.errstate(invalid="ignore"):  # inf - inf, as the scripts' run_command lets it be
                ours.update(batch)
                numpy_update(reference, batch)
            assert same(ours.mean, reference.mean) and same(ours.var, reference.var) and ours.count == reference.count, t
        assert bad is None or np.isnan(ours.var).any()  # the non-finite row reached the statistics
    envs = NormalizeObservation(SameStepEnvs("CartPole-v1", 1))
    envs.rms.mean, envs.rms.var = rng.standard_normal(4), rng.uniform(1e-3, 2, 4)
    obs = np.concatenate([rng.standard_normal((500, 4)) * 3, [[np.inf, -np.inf, np.nan, 0.0]]]).astype(np.float32)
    clipped = np.clip((obs - envs.rms.mean) / np.sqrt(envs.rms.var + envs.epsilon), -10, 10).astype(np.float32)
    assert np.abs(clipped[:-1]).max() == 10 and np.array_equal(envs.normalize(obs), clipped, equal_nan=True)
    low, high = np.array([-1.0, -0.4, 0.0], np.float32), np.array([1.0, 2.0, 0.0], np.float32)  # an action box, one side flat
    actions = np.concatenate([rng.standard_normal((500, 3)) * 2, [[np.nan, np.inf, -np.inf]]]).astype(np.float32)
    ours = [clip(action, low, high) for action in actions]  # as the envs and the evaluations clip each action
    assert all(a.dtype == np.float32 and np.array_equal(a, np.clip(b, low, high), equal_nan=True) for a, b in zip(ours, actions))


def test_reward_normalisation_is_gymnasiums_wrapper_then_a_clip_at_10():
    """The same actions through the plain env (raw rewards, replayed through ours) and through gymnasium's wrapper."""
    actions = np.random.default_rng(0).uniform(-1, 1, (400, 1)).astype(np.float32)
    runs = {}
    for name, env in (("raw", gym.make("MountainCarContinuous-v0")),
                      ("theirs", gym.wrappers.NormalizeReward(gym.make("MountainCarContinuous-v0"), gamma=0.99))):
        env.reset(seed=0)
        rewards, terminated = [], []
        for action in actions:
            _, reward, term, trunc, _ = env.step(action)
            rewards.append(float(reward))
            terminated.append(term)
            if term or trunc:
                env.reset()
        runs[name] = (np.array(rewards, np.float32), np.array(terminated))
    ours = RewardNormalizer(1, 0.99)(runs["raw"][0][:, None], runs["raw"][1][:, None])[:, 0]
    np.testing.assert_allclose(ours, np.clip(runs["theirs"][0], -10, 10), rtol=1e-5)
    assert not np.allclose(ours, runs["raw"][0])


def test_the_reward_the_learner_sees_changes_its_learning_and_never_the_raw_return(tmp_path):
    teacher = tmp_path / "teacher.pt"
    tiny_teacher(teacher)
    plain = read_episodes(ppo_baseline.main(short_run(ppo_baseline.Args, tmp_path, "plain", seed=2, eval_interval=0))[0])
    normed = read_episodes(ppo_baseline.main(short_run(ppo_baseline.Args, tmp_path, "normed", seed=2, eval_interval=0, norm_reward=True,
                                                       reward_scale=3.0))[0])
    first = plain["global_step"] <= 512  # the first rollout is the same policy's: the same raw returns
    np.testing.assert_array_equal(plain["return"][first], normed["return"][: first.sum()])
    assert not np.array_equal(plain["return"], normed["return"][: len(plain["return"])])  # the learner saw other rewards


def test_the_student_is_scored_deterministically_and_sampled_on_new_start_states_each_evaluation(tmp_path):
    run_dir = ppo_baseline.main(short_run(ppo_baseline.Args, tmp_path, "eval", eval_interval=512, eval_episodes=3))[0]
    import csv

    rows = list(csv.DictReader(open(f"{run_dir}/{EVAL_FILE}")))
    assert {r["mode"] for r in rows} == {"deterministic", "sampled"} and len(rows) == 2 * 2 * 3
    seeds = {}
    for r in rows:
        seeds.setdefault((int(r["global_step"]), r["mode"]), []).append(int(r["seed"]))
    assert seeds[(512, "deterministic")] == seeds[(512, "sampled")] == [PERIODIC_EVAL_SEED_OFFSET + i for i in range(3)]
    assert seeds[(1024, "deterministic")] == [PERIODIC_EVAL_SEED_OFFSET + 3 + i for i in range(3)]  # distinct states each time
    assert sorted(read_evaluations(run_dir)) == [512, 1024] and sorted(read_evaluations(run_dir, "sampled")) == [512, 1024]


def test_evaluation_never_moves_the_observation_statistics(tmp_path):
    off = read_episodes(ppo_continuous.main(short_run(ppo_continuous.Args, tmp_path, "off", eval_interval=0))[0])
    on = read_episodes(ppo_continuous.main(short_run(ppo_continuous.Args, tmp_path, "on", eval_interval=256, eval_episodes=2))[0])
    np.testing.assert_array_equal(off["return"], on["return"])


class MeanHalf(torch.nn.Module):
    def forward(self, obs):
        return torch.full((len(obs), 2), 0.5)


@pytest.mark.slow
def test_a_saved_continuous_agent_is_evaluated_on_its_mean_action_with_its_observation_statistics(tmp_path):
    from common.evaluate import agent_policy

    meta = dict(env_id="Echo-v0", obs_dim=3, n_actions=2, hidden_sizes=[4], action_space="continuous", log_std=[0.0, 0.0])
    act = agent_policy(MeanHalf(), meta, sample=False, rng=np.random.default_rng(0))
    np.testing.assert_array_equal(act(np.zeros((2, 3), np.float32), None, None), np.full((2, 2), 0.5))  # the mean, not an index
    sampled = agent_policy(MeanHalf(), meta, sample=True, rng=np.random.default_rng(0))(np.zeros((500, 3), np.float32), None, None)
    assert abs(sampled.mean() - 0.5) < 0.1 and 0.9 < sampled.std() < 1.1
    run_dir = ppo_continuous.main(short_run(ppo_continuous.Args, tmp_path, "saved", eval_interval=0, save_model=True))[0]
    payload = torch.load(f"{run_dir}/agent.pt", weights_only=True)
    assert len(payload["meta"]["obs_mean"]) == len(payload["meta"]["obs_var"]) == 8 and payload["meta"]["obs_clip"] == 10.0
    result = run_script("-m", "common.evaluate", f"{run_dir}/agent.pt", "--episodes", "2")
    assert result.returncode == 0 and ", the mean action: mean raw return" in result.stdout, result.stderr


def test_jsrls_combined_policy_is_the_guide_for_h_steps_then_the_student():
    class Guide:
        def __call__(self, obs):
            return np.tile([0.0, 1.0], (len(obs), 1))  # always action 1

    class Student:
        def __call__(self, obs):
            return np.tile([1.0, 0.0], (len(obs), 1))  # always action 0

    taken = []

    class Recording(gym.Wrapper):
        def step(self, action):
            taken.append(action)
            return super().step(action)

    envs = [Recording(gym.make("Counter-v0"))]
    mean, steps = jump_start.evaluate_combined(envs, 0, Guide(), Student(), lambda obs: obs, 2)
    assert taken == [1, 1, 0, 0, 0] and steps == 5 and mean == 5.0  # the first episode is truncated at t = 5


def test_jsrl_counts_its_curriculum_evaluations_as_env_steps(tmp_path):
    import json

    teacher = tmp_path / "teacher.pt"
    tiny_teacher(teacher)
    run_dir = ppo_jsrl.main(short_run(ppo_jsrl.Args, tmp_path, "jsrl", teacher=str(teacher), guide_steps=20, jsrl_eval_interval=512,
                                      jsrl_eval_episodes=2, eval_interval=0))[0]
    summary = json.load(open(f"{run_dir}/summary.json"))
    combined = read_updates(run_dir)["jsrl/combined_return"]
    assert summary["curriculum_env_steps"] > 0 and len(combined[0]) == 2  # evaluated at 512 and 1024


def test_jsrls_curriculum_evaluations_are_paid_out_of_its_budget(tmp_path):
    import json

    teacher = tmp_path / "teacher.pt"
    tiny_teacher(teacher)
    budget = 4096
    run_dirs = ppo_jsrl.main(short_run(ppo_jsrl.Args, tmp_path, "jsrl{seed}", seeds=(3, 4), teacher=str(teacher), guide_steps=20,
                                       total_timesteps=budget, jsrl_eval_interval=512, jsrl_eval_episodes=4, eval_interval=1024,
                                       eval_episodes=2))
    for run_dir in run_dirs:  # each seed of the pack by its own count
        summary = json.load(open(f"{run_dir}/summary.json"))
        steps, spent = read_updates(run_dir)["jsrl/env_steps_spent"]  # rollouts and curriculum evaluations, every update
        assert summary["global_step"] == steps[-1] < budget and summary["global_step"] + summary["curriculum_env_steps"] == spent[-1]
        assert spent[-1] >= budget and all(spent[:-1] < budget)  # it stopped at the first update past its budget
        assert max(read_evaluations(run_dir)) == steps[-1]  # its final evaluation, where it stopped
        assert read_episodes(run_dir)["global_step"].max() <= steps[-1]  # and nothing after


def test_each_jsrl_seed_evaluates_its_curriculum_on_start_states_of_its_own(tmp_path, monkeypatch):
    from common.evaluate import run_episodes

    evaluations = []  # each curriculum evaluation's env seeds, in order: the first update's seed 3's, then seed 4's

    def recording(envs, seeds, act):
        evaluations.append(list(seeds))
        return run_episodes(envs, seeds, act)

    teacher = tmp_path / "teacher.pt"
    tiny_teacher(teacher)
    monkeypatch.setattr(jump_start, "run_episodes", recording)
    ppo_jsrl.main(short_run(ppo_jsrl.Args, tmp_path, "jsrl{seed}", seeds=(3, 4), teacher=str(teacher), guide_steps=20,
                            jsrl_eval_interval=512, jsrl_eval_episodes=2, eval_interval=0))
    seed3, seed4 = evaluations[:2]
    assert seed3 == [2**32 * 4 + 4_000_000, 2**32 * 4 + 4_000_001] and seed4 == [2**32 * 5 + 4_000_000, 2**32 * 5 + 4_000_001]
    env = gym.make("LunarLander-v3")
    assert not np.array_equal(env.reset(seed=seed3[0])[0], env.reset(seed=seed4[0])[0])  # so their start states differ
    assert min(seed3 + seed4) > 2**32 > PERIODIC_EVAL_SEED_OFFSET + 10**6  # none a run seed, a training or a student-alone one


def test_a_jsrl_seed_whose_budget_is_spent_sits_out_while_its_pack_goes_on(tmp_path, monkeypatch):
    seeds = {}  # each seed's student policy, in the order the pack first evaluates them: seed 3's, then seed 4's

    def evaluate(envs, k, guide, policy, normalize, guide_steps):  # seed 3's evaluations cost 1500 env steps, seed 4's 10
        seeds.setdefault(id(policy), len(seeds))
        return 0.0, 1500 if seeds[id(policy)] == 0 else 10

    teacher = tmp_path / "teacher.pt"
    tiny_teacher(teacher)
    monkeypatch.setattr(jump_start, "evaluate_combined", evaluate)
    flags = dict(teacher=str(teacher), guide_steps=20, total_timesteps=4096, jsrl_eval_interval=512, eval_interval=0, save_model=True)
    pack = ppo_jsrl.main(short_run(ppo_jsrl.Args, tmp_path, "pack{seed}", seeds=(3, 4), **flags))
    stops = [read_updates(run_dir)["jsrl/env_steps_spent"][0][-1] for run_dir in pack]
    assert stops == [1536, 4096]  # 512 + 1500 each update: seed 3 spends its budget at its third update
    seeds.clear()
    solo = ppo_jsrl.main(short_run(ppo_jsrl.Args, tmp_path, "solo{seed}", seeds=(3,), **flags))[0]
    assert read_updates(solo)["jsrl/env_steps_spent"][0][-1] == 1536
    packed, alone = (torch.load(f"{d}/agent.pt", weights_only=True)["state_dict"] for d in (pack[0], solo))
    for name in alone:  # seed 3 was not stepped while seed 4 went on (a pack rounds otherwise than a solo run, so: close)
        torch.testing.assert_close(packed[name], alone[name], rtol=0, atol=1e-5)


@pytest.mark.parametrize("flags", [dict(regret_action="mean"), dict(regret_normalize=True),
                                   dict(regret_action="mean", regret_normalize=True)])
def test_the_continuous_regret_options_shape_the_reward_and_log_its_scale(tmp_path, flags):
    tiny_critic_teacher(tmp_path / "teacher.pt")
    run_dir = ppo_prm_continuous.main(short_run(ppo_prm_continuous.Args, tmp_path, "prm", teacher=str(tmp_path / "teacher.pt"),
                                                eval_interval=0, **flags))[0]
    updates = read_updates(run_dir)
    assert {"prm/regret_mean", "prm/abs_reward_mean", "prm/score_mean"} <= set(updates)
    if flags.get("regret_normalize"):  # the charged regret is the regret over its running std: about 1 on average
        charged = -updates["prm/score_mean"][1] / 1.0
        assert 0.05 < charged[-1] < 20 and charged[-1] != pytest.approx(updates["prm/regret_mean"][1][-1])


def test_the_mean_action_regret_charges_no_exploration_noise():
    """With the teacher's own action as the student's mean, regret-action mean charges 0 however wide the policy is."""
    from tests.test_continuous import HandBuiltTeacher

    teacher = HandBuiltTeacher()
    low, high = -np.ones(2, np.float32), np.ones(2, np.float32)
    obs = np.zeros((50, 1, 3), np.float32)
    mean = np.full((50, 1, 2), 0.5, np.float32)
    drawn = mean + np.random.default_rng(0).standard_normal(mean.shape).astype(np.float32)
    for actions, expected_zero in ((mean, True), (drawn, False)):
        q_teacher, q_taken = ppo_prm_continuous.teacher_values(teacher, obs, np.clip(actions, low, high), low, high)
        regret = ppo_prm_continuous.continuous_regret(q_teacher, q_taken)
        assert (np.abs(regret).max() < 1e-6) == expected_zero
