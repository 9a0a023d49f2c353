"""The teacher-guided peers of PRM: kickstarting and JSRL, checked by hand, and the student-only evaluation."""

import json
import math
import os

import numpy as np
import pytest
import torch

import ppo_baseline
import ppo_bc
import ppo_hurl
import ppo_jsrl
import ppo_kickstart
from common import jump_start
from common.checkpoint import load_checkpoint
from common.cli import UserError
from common.env import SameStepEnvs
from common.evaluate import read_evaluations
from common.metrics import read_episodes, read_updates
from common.teacher import load_teacher, save_teacher, score_range
from tests.helpers import CounterEnv, script_modules, short_run, tiny_teacher  # noqa: F401  (CounterEnv registers Counter-v0)

# ------------------------------------------------------------------ kickstarting


def test_distillation_loss_on_two_states_by_hand():
    # state 1: teacher (0.5, 0.5), student (0.25, 0.75): H = -(0.5 log 0.25 + 0.5 log 0.75)
    # state 2: teacher one-hot on action 0, student (0.9, 0.1): H = -log 0.9
    teacher = torch.tensor([[0.5, 0.5], [1.0, 0.0]])
    student_log_probs = torch.log(torch.tensor([[0.25, 0.75], [0.9, 0.1]]))
    expected = (-(0.5 * math.log(0.25) + 0.5 * math.log(0.75)) - math.log(0.9)) / 2
    assert ppo_kickstart.distillation_loss(teacher, student_log_probs).item() == pytest.approx(expected, rel=1e-6)
    # its minimum over the student is at the teacher's policy, where it is the teacher's entropy
    at_teacher = ppo_kickstart.distillation_loss(teacher[:1], torch.log(teacher[:1]))
    assert at_teacher.item() == pytest.approx(math.log(2), rel=1e-6)


def test_teacher_policy_is_boltzmann_and_one_hot_at_temperature_zero():
    q = torch.tensor([[1.0, 1.1, 0.9]])
    probs = ppo_kickstart.teacher_policy(q, 0.1)
    expected = np.exp(np.array([1.0, 1.1, 0.9]) / 0.1)
    np.testing.assert_allclose(probs.numpy()[0], expected / expected.sum(), rtol=1e-5)
    assert ppo_kickstart.teacher_policy(q, 0.0).tolist() == [[0.0, 1.0, 0.0]]


def test_kick_coefficient_decays_linearly_to_zero():
    assert ppo_kickstart.kick_coefficient(2.0, 0.5, 0.0) == 2.0
    assert ppo_kickstart.kick_coefficient(2.0, 0.5, 0.25) == pytest.approx(1.0)
    assert ppo_kickstart.kick_coefficient(2.0, 0.5, 0.5) == 0.0 and ppo_kickstart.kick_coefficient(2.0, 0.5, 0.9) == 0.0
    assert ppo_kickstart.kick_coefficient(2.0, 0.0, 0.0) == 0.0  # no decay window: no kickstarting


def test_kickstarting_moves_the_student_towards_the_teacher(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    teacher = tmp_path / "teacher.pt"
    tiny_teacher(teacher)
    agreement = {}
    for coef in (0.0, 5.0):  # the same seed with and without the distillation loss
        run = short_run(ppo_kickstart.Args, tmp_path, f"kick{coef}", teacher=str(teacher), kick_coef=coef, kick_decay_fraction=1.0,
                        teacher_temperature=0.0, total_timesteps=2048, num_steps=512, update_epochs=10, eval_interval=0)
        scalars = EventAccumulator(ppo_kickstart.main(run)[0]).Reload()
        agreement[coef] = [e.value for e in scalars.Scalars("kick/teacher_agreement")]
    assert agreement[5.0][0] == agreement[0.0][0]  # the first rollout is collected before any update
    assert agreement[5.0][-1] > agreement[0.0][-1] + 0.2  # then the student comes to act as its teacher
    assert [round(e.value, 6) for e in scalars.Scalars("kick/coef")] == [5.0, 3.75, 2.5, 1.25]
    assert len(scalars.Scalars("kick/distill_loss")) == 4


def test_qdagger_weight_by_hand():
    # returns normalised from random (-200 -> 0) to teacher (200 -> 1): a mean of 0 is halfway, so half the weight is left
    assert ppo_kickstart.qdagger_coefficient(2.0, [0.0] * 10, -200.0, 200.0) == pytest.approx(1.0)
    assert ppo_kickstart.qdagger_coefficient(2.0, [0.0] * 9, -200.0, 200.0) == 2.0  # fewer than 10 episodes: the full weight
    assert ppo_kickstart.qdagger_coefficient(2.0, [-500.0] * 5 + [250.0] * 10, -200.0, 200.0) == 0.0  # past the teacher: none
    assert ppo_kickstart.qdagger_coefficient(2.0, [-300.0] * 10, -200.0, 200.0) == pytest.approx(2.5)  # below random: more
    # MountainCar's returns are all negative: the normalisation is what keeps the weight in range
    assert ppo_kickstart.qdagger_coefficient(1.0, [-150.0] * 10, -200.0, -100.0) == pytest.approx(0.5)


def test_qdagger_weight_follows_each_seeds_own_returns_in_a_pack(tmp_path):
    teacher = tmp_path / "teacher.pt"
    q = tiny_teacher(teacher)
    save_teacher(str(teacher), q, dict(load_teacher(str(teacher))[1], evaluation=dict(mean_return=0.0)), replace=True)
    random_return = score_range(dict(evaluation=dict(mean_return=0.0)), "LunarLander-v3")[0]
    run_dirs = ppo_kickstart.main(short_run(ppo_kickstart.Args, tmp_path, "q{seed}", seeds=(3, 4), teacher=str(teacher),
                                            kick_schedule="qdagger", total_timesteps=2048, eval_interval=0))
    weights = []
    for run_dir in run_dirs:
        episodes, updates = read_episodes(run_dir), np.genfromtxt(os.path.join(run_dir, "updates.csv"), delimiter=",", names=True,
                                                                  dtype=None, encoding=None)
        logged = [float(u["value"]) for u in updates if u["name"] == "kick/coef"]
        for update, step in enumerate(range(512, 2049, 512)):  # each update's weight from the returns of the episodes before it
            recent = list(episodes["return"][episodes["global_step"] <= step])
            assert logged[update] == pytest.approx(ppo_kickstart.qdagger_coefficient(1.0, recent, random_return, 0.0), rel=1e-5)
        weights.append(logged)
    assert weights[0][-1] != weights[1][-1] and min(weights[0][-1], weights[1][-1]) < 1.0  # each seed its own, and it moved


def test_qdagger_refuses_a_teacher_without_a_test_return_in_one_line(tmp_path):
    tiny_teacher(tmp_path / "teacher.pt")  # no evaluation in its meta
    with pytest.raises(UserError, match="no teacher test return for LunarLander-v3"):
        ppo_kickstart.main(short_run(ppo_kickstart.Args, tmp_path, "q", teacher=str(tmp_path / "teacher.pt"), kick_schedule="qdagger"))


# ------------------------------------------------------------------ JSRL


class GuideAlwaysOne:
    """A guide whose greedy action is always 1 (logits in numpy, as NumpyMLP gives)."""

    def __call__(self, obs):
        return np.tile([0.0, 1.0], (len(obs), 1))


class StudentAlwaysZero:
    def __call__(self, obs):
        return np.tile([100.0, -100.0], (len(obs), 1))


def test_the_guide_acts_the_first_h_steps_of_each_episode_and_every_step_counts():
    envs = SameStepEnvs("Counter-v0")  # episodes of 5 (truncated), 3 (terminated), 5, ... steps
    next_obs = envs.reset(seed=0)
    guided_count = np.zeros(1, np.int64)
    rollout, _ = ppo_jsrl.collect_rollout(envs, StudentAlwaysZero(), np.random.default_rng(0), next_obs, 15,
                                          GuideAlwaysOne(), 2, guided_count)
    t = rollout["obs"][:, 0, 0]  # the step within its episode
    assert rollout["guided"][:, 0].tolist() == (t < 2).tolist()
    assert rollout["actions"][:, 0].tolist() == (t < 2).astype(int).tolist()  # the guide's 1, then the student's 0
    assert len(rollout["obs"]) == 15 and rollout["guided"].sum() == 8  # 2 + 2 + 2 guided, 2 of the cut 4th episode
    assert [(length, guided) for _, _, _, length, guided in rollout["episodes"]] == [(5, 2), (3, 2), (5, 2)]
    assert guided_count[0] == 2  # the 4th episode is unfinished: its 2 guided steps carry over
    # an episode shorter than h is the guide's all through
    envs = SameStepEnvs("Counter-v0")
    rollout, _ = ppo_jsrl.collect_rollout(envs, StudentAlwaysZero(), np.random.default_rng(0), envs.reset(seed=0), 8,
                                          GuideAlwaysOne(), 4, np.zeros(1, np.int64))
    assert [(length, guided) for _, _, _, length, guided in rollout["episodes"]] == [(5, 4), (3, 3)]


def test_the_random_strategy_gives_each_episode_the_h_drawn_as_it_begins():
    envs = SameStepEnvs("Counter-v0")  # episodes of 5 (truncated), 3 (terminated), 5, ... steps
    draws, asked = iter([0, 4, 1]), []

    def redraw(i):
        asked.append(i)
        return next(draws)

    h = np.array([2])  # the first episode's
    rollout, _ = ppo_jsrl.collect_rollout(envs, StudentAlwaysZero(), np.random.default_rng(0), envs.reset(seed=0), 15,
                                          GuideAlwaysOne(), h, np.zeros(1, np.int64), redraw)
    assert rollout["guide_steps"][:, 0].tolist() == [2] * 5 + [0] * 3 + [4] * 5 + [1] * 2 and asked == [0, 0, 0] and h[0] == 1
    t = rollout["obs"][:, 0, 0]  # the step within its episode
    assert rollout["guided"][:, 0].tolist() == (t < rollout["guide_steps"][:, 0]).tolist()
    assert [(length, guided) for _, _, _, length, guided in rollout["episodes"]] == [(5, 2), (3, 0), (5, 4)]


def test_jsrl_random_draws_h_in_0_to_h0_from_the_seeds_own_stream_and_never_evaluates(tmp_path, monkeypatch):
    import json

    def never(*_):
        raise AssertionError("the random strategy evaluated the combined policy")

    teacher = tmp_path / "teacher.pt"
    tiny_teacher(teacher)
    monkeypatch.setattr(jump_start, "evaluate_combined", never)
    run_dir = ppo_jsrl.main(short_run(ppo_jsrl.Args, tmp_path, "random", seed=3, teacher=str(teacher), guide_steps=20,
                                      jsrl_strategy="random", jsrl_eval_interval=512, eval_interval=0))[0]
    episodes = read_episodes(run_dir)
    rng = np.random.default_rng([3, ppo_jsrl.JSRL_RANDOM_STREAM])  # one env: an h for its first episode, then one as each begins
    draws = np.array([rng.integers(21) for _ in episodes["length"]])
    assert len(set(draws)) > 3 and np.array_equal(episodes["guided_steps"], np.minimum(draws, episodes["length"]))
    updates = read_updates(run_dir)
    steps, spent = updates["jsrl/env_steps_spent"]
    assert "jsrl/combined_return" not in updates and np.array_equal(steps, spent)  # no evaluation: nothing charged
    assert json.load(open(f"{run_dir}/summary.json"))["curriculum_env_steps"] == 0
    assert all(0 <= h <= 20 for h in updates["jsrl/guide_steps"][1])  # each rollout's mean h


def test_the_curriculum_steps_down_by_jsrls_rule_with_its_best_kept_across_stages():
    curriculum = jump_start.JumpStartCurriculum(100, 4, window=2, tolerance=0.05)
    assert curriculum.levels == [100, 75, 50, 25, 0]
    curriculum.update(100.0)  # fewer evaluations than the window: nothing decided
    assert curriculum.guide_steps == 100 and curriculum.best == -np.inf
    curriculum.update(200.0)  # the first full window (mean 150) only sets the bar
    assert curriculum.guide_steps == 100 and curriculum.best == 150.0
    curriculum.update(100.0)  # mean 150 >= 150 - 0.05 * 150: h steps down
    assert curriculum.guide_steps == 75 and curriculum.best == 150.0
    curriculum.update(130.0)  # mean 115 < 142.5: h stays, and best is still the earlier stage's
    assert curriculum.guide_steps == 75 and curriculum.best == 150.0
    curriculum.update(160.0)  # mean 145 >= 142.5: down again
    assert curriculum.guide_steps == 50
    curriculum = jump_start.JumpStartCurriculum(100, 2, window=1, tolerance=0.05)
    curriculum.update(-100.0)  # a negative best: the tolerance is of its size, |best|
    curriculum.update(-104.0)  # -104 >= -100 - 5
    assert curriculum.guide_steps == 50
    for _ in range(5):
        curriculum.update(-104.0)
    assert curriculum.guide_steps == 0  # the last stage is the student alone, for good
    curriculum.update(1e9)
    assert curriculum.guide_steps == 0


def test_guided_steps_stay_out_of_the_update_and_guided_episodes_out_of_the_returns(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    teacher = tmp_path / "teacher.pt"
    tiny_teacher(teacher)
    run_dir = ppo_jsrl.main(short_run(ppo_jsrl.Args, tmp_path, "jsrl", teacher=str(teacher), guide_steps=40, eval_interval=0))[0]
    episodes = read_episodes(run_dir)
    assert (episodes["guided_steps"] > 0).all()  # h stays 40 in 1024 steps: every episode began with the guide
    scalars = EventAccumulator(run_dir).Reload()
    assert "charts/episodic_return" not in scalars.Tags()["scalars"]  # so none is shown as the student's return
    assert len(scalars.Scalars("charts/guided_return")) == len(episodes["return"])
    share = [e.value for e in scalars.Scalars("jsrl/guide_share")]
    assert all(0 < x < 1 for x in share) and [e.value for e in scalars.Scalars("jsrl/guide_steps")] == [40, 40]


def test_a_rollout_the_guide_acted_all_through_skips_the_update(tmp_path):
    teacher = tmp_path / "teacher.pt"
    tiny_teacher(teacher)
    args = short_run(ppo_jsrl.Args, tmp_path, "all-guided", teacher=str(teacher), guide_steps=1000, eval_interval=512, eval_episodes=1)
    run_dir = ppo_jsrl.main(args)[0]
    episodes = read_episodes(run_dir)
    assert (episodes["guided_steps"] == episodes["length"]).all()  # h = 1000: the guide acts every step
    assert sorted(read_evaluations(run_dir)) == [512, 1024]  # evaluated on schedule all the same


def test_default_guide_steps_are_the_teachers_mean_test_episode_length():
    from common.teacher import DEFAULT_TEACHER, load_teacher

    meta = load_teacher(DEFAULT_TEACHER)[1]
    assert round(meta["cost"]["test_env_steps"] / meta["evaluation"]["episodes"]) == 189


# ------------------------------------------------------------------ equivalences


@pytest.mark.parametrize("script, overrides", [(ppo_kickstart, dict(kick_coef=0.0)), (ppo_jsrl, dict(guide_steps=0)),
                                              (ppo_jsrl, dict(guide_steps=0, jsrl_strategy="random")), (ppo_hurl, dict(hurl_lambda0=1.0)),
                                              (ppo_bc, dict(bc_episodes=0))])
def test_the_method_switched_off_is_the_baseline_run_for_run(tmp_path, script, overrides):
    teacher = tmp_path / "teacher.pt"
    tiny_teacher(teacher)
    baseline_dir = ppo_baseline.main(short_run(ppo_baseline.Args, tmp_path, "baseline", seed=3, save_model=True))[0]
    method_dir = script.main(short_run(script.Args, tmp_path, "method", seed=3, teacher=str(teacher), save_model=True, **overrides))[0]
    baseline, method = read_episodes(baseline_dir), read_episodes(method_dir)
    assert len(baseline["return"]) > 5
    assert np.array_equal(baseline["return"], method["return"]) and np.array_equal(baseline["global_step"], method["global_step"])
    # the returns can hide a small difference in the update; the actor's last weights cannot
    weights = [load_checkpoint(os.path.join(d, "agent.pt"), "agent")["state_dict"] for d in (baseline_dir, method_dir)]
    assert weights[0].keys() == weights[1].keys() and all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])


@pytest.mark.parametrize("script", script_modules(), ids=lambda m: m.__name__)
def test_evaluation_leaves_training_unchanged(tmp_path, script):
    teacher = tmp_path / "teacher.pt"
    tiny_teacher(teacher)
    fields = script.Args.__dataclass_fields__
    extra = {**(dict(teacher=str(teacher)) if "teacher" in fields else {}), **(dict(guide_steps=40) if "guide_steps" in fields else {}),
             **(dict(bc_episodes=2, bc_epochs=2) if "bc_episodes" in fields else {})}
    off = script.main(short_run(script.Args, tmp_path, "off", seed=5, eval_interval=0, **extra))[0]
    on = script.main(short_run(script.Args, tmp_path, "on", seed=5, eval_interval=512, eval_episodes=2, **extra))[0]
    assert np.array_equal(read_episodes(off)["return"], read_episodes(on)["return"])
    evaluations = read_evaluations(on)
    start = json.loads((tmp_path / "on" / "summary.json").read_text()).get("bc_teacher_steps", 0)  # BC's PPO begins after its teacher
    assert sorted(evaluations) == [start + 512, start + 1024] and all(len(r) == 2 for r in evaluations.values())
    assert read_evaluations(off) == {}
