"""dqn_jsrl.py: train_teacher.py's DQN with a JSRL guide, whose transitions go into its replay buffer; scored as the student alone."""

import json
import os

import numpy as np
import pytest
import torch

import dqn_jsrl
import train_teacher
from common import jump_start
from common.evaluate import read_evaluations
from common.metrics import read_episodes, read_updates
from common.teacher import QNetwork, load_teacher, save_teacher
from tests.helpers import tiny_teacher  # importing it registers Counter-v0: obs [t, episode], episodes of 5, 3, 5, ... steps

# a tiny DQN on CartPole: 2,000 steps, ~450 gradient steps of a 16-unit network, a second or two
CARTPOLE = dict(env_id="CartPole-v1", total_timesteps=2000, learning_starts=200, train_frequency=4, gradient_steps=1, batch_size=32,
                buffer_size=2000, hidden_sizes=(16,), target_network_frequency=100, exploration_fraction=0.5, eval_episodes=2,
                test_episodes=2, progress_interval=1e9, snapshot_steps=(2000,))


def weights(path) -> dict:
    return torch.load(path, weights_only=True)["state_dict"]


def cartpole_run(tmp_path, name, **flags) -> str:
    """A dqn_jsrl.py run on CARTPOLE, a random CartPole teacher its guide; its saved path (the snapshot at 2,000 is beside it)."""
    if not (tmp_path / "guide.pt").exists():
        tiny_teacher(tmp_path / "guide.pt", env_id="CartPole-v1", obs_dim=4, n_actions=2)
    args = dqn_jsrl.Args(**CARTPOLE, teacher=str(tmp_path / "guide.pt"), runs_dir=str(tmp_path), run_name=name,
                         save_path=str(tmp_path / f"{name}.pt"), **flags)
    return dqn_jsrl.main(args)


@pytest.mark.parametrize("strategy", ["curriculum", "random"])
def test_guide_steps_0_is_train_teachers_training_bit_for_bit(tmp_path, strategy):
    """Same draws, same weights: the online network at the last step (a snapshot in both) and every training episode, though
    dqn_jsrl evaluates its student every 500 steps (its evaluator's RNG and envs are its own) and train_teacher validates once."""
    teacher_args = train_teacher.Args(**CARTPOLE, eval_interval=2000, runs_dir=str(tmp_path), run_name="teacher",
                                      save_path=str(tmp_path / "teacher.pt"))
    teacher = train_teacher.main(teacher_args)
    student = cartpole_run(tmp_path, "student", guide_steps=0, jsrl_strategy=strategy, eval_interval=500)
    ours, theirs = weights(train_teacher.snapshot_path(student, 2000)), weights(train_teacher.snapshot_path(teacher, 2000))
    assert ours.keys() == theirs.keys() and all(torch.equal(ours[k], theirs[k]) for k in ours)
    mine, yours = read_episodes(str(tmp_path / "student")), read_episodes(str(tmp_path / "teacher"))
    assert all(np.array_equal(mine[c], yours[c]) for c in ("global_step", "return", "length")) and not mine["guided_steps"].any()
    assert sorted(read_evaluations(str(tmp_path / "student"))) == [500, 1000, 1500, 2000]
    # and a guide that acts does change them (so this test can fail)
    guided = cartpole_run(tmp_path, "guided", guide_steps=3, jsrl_eval_interval=10**6, eval_interval=2000)
    assert not all(torch.equal(a, b) for a, b in zip(weights(train_teacher.snapshot_path(guided, 2000)).values(), ours.values()))


def counter_guide(path, test_env_steps=None):
    """A guide for Counter-v0 whose greedy action is always 1 (zero weights, bias [0, 1]); test_env_steps: a test in its meta."""
    torch.manual_seed(0)
    q = QNetwork(2, 2, (4,))
    with torch.no_grad():
        for p in q.parameters():
            p.zero_()
        q.net[-1].bias[1] = 1.0
    meta = dict(env_id="Counter-v0", obs_dim=2, n_actions=2, hidden_sizes=[4], total_timesteps=0, seed=0)
    if test_env_steps is not None:  # as train_teacher.py records its test: 10 episodes of that many steps in all
        meta.update(evaluation=dict(episodes=10), cost=dict(test_env_steps=test_env_steps))
    save_teacher(str(path), q, meta)
    return str(path)


def recorded_buffers(monkeypatch) -> list:
    """The replay buffers dqn_jsrl.py makes from now on, in the order made."""
    buffers = []

    class Buffer(dqn_jsrl.ReplayBuffer):
        def __init__(self, *args):
            super().__init__(*args)
            buffers.append(self)

    monkeypatch.setattr(dqn_jsrl, "ReplayBuffer", Buffer)
    return buffers


def counter_run(tmp_path, monkeypatch, name, **flags):
    """A dqn_jsrl.py run on Counter-v0 whose learner acts at random (learning_starts covers it), the counter guide acting 1;
    returns (run folder, its replay buffer's transitions (obs, actions) in order, the policies its student evaluations ran)."""
    buffers, evaluated, student_alone = recorded_buffers(monkeypatch), [], dqn_jsrl.evaluate_runs

    def evaluate_runs(runs, global_step, final=False):
        evaluated.append(runs[0].policy)
        return student_alone(runs, global_step, final)

    monkeypatch.setattr(dqn_jsrl, "evaluate_runs", evaluate_runs)
    fields = dict(env_id="Counter-v0", total_timesteps=120, learning_starts=120, buffer_size=200, batch_size=8, hidden_sizes=(8,),
                  eval_interval=40, eval_episodes=2, test_episodes=2, progress_interval=1e9, runs_dir=str(tmp_path), run_name=name,
                  save_path=str(tmp_path / f"{name}.pt"))
    fields.update(flags)
    dqn_jsrl.main(dqn_jsrl.Args(**fields))
    buffer = buffers[0]
    return str(tmp_path / name), buffer.obs[:buffer.size], buffer.actions[:buffer.size], evaluated


def test_the_delayed_reward_mode_pays_the_learner_each_episode_at_its_end_and_logs_raw_returns(tmp_path, monkeypatch):
    buffers = recorded_buffers(monkeypatch)
    guide = counter_guide(tmp_path / "guide.pt", test_env_steps=20)
    for mode in ("dense", "delayed"):  # Counter-v0 pays 1 a step; its episodes are truncated at 5 steps and terminate at 3 in turn
        dqn_jsrl.main(dqn_jsrl.Args(env_id="Counter-v0", total_timesteps=40, learning_starts=40, buffer_size=64, batch_size=8,
                                    hidden_sizes=(8,), eval_interval=40, eval_episodes=1, test_episodes=1, progress_interval=1e9,
                                    guide_steps=0, teacher=guide,
                                    reward_mode=mode, runs_dir=str(tmp_path), run_name=mode, save_path=str(tmp_path / f"{mode}.pt")))
    dense, delayed = buffers
    lengths = [s.stop - s.start for s in episodes_in(delayed.obs[:delayed.size])][:-1]  # the last may be cut by the budget
    ends = np.cumsum(lengths) - 1
    assert (dense.rewards[:ends[-1] + 1] == 1).all() and lengths[:2] == [5, 3]
    np.testing.assert_array_equal(delayed.rewards[ends], lengths)  # the episode's raw return, paid at its last step
    assert delayed.rewards[:ends[-1] + 1].sum() == sum(lengths) and (delayed.terminated[ends] == 1).all()  # a paid end ends it
    np.testing.assert_array_equal(read_episodes(str(tmp_path / "dense"))["return"], read_episodes(str(tmp_path / "delayed"))["return"])


def episodes_in(obs: np.ndarray) -> list:
    """The buffer's transitions split by episode (Counter-v0's obs[0] is the step within its episode: 0 starts one)."""
    starts = list(np.flatnonzero(obs[:, 0] == 0)) + [len(obs)]
    return [slice(a, b) for a, b in zip(starts[:-1], starts[1:])]


def test_the_guide_acts_exactly_the_first_h_steps_and_its_transitions_are_in_the_buffer(tmp_path, monkeypatch):
    guide = counter_guide(tmp_path / "guide.pt", test_env_steps=20)  # h0 by default: its mean test episode length, 2
    run_dir, obs, actions, evaluated = counter_run(tmp_path, monkeypatch, "jsrl", teacher=guide, jsrl_eval_interval=10**6,
                                                   snapshot_steps=(120,))
    t = obs[:, 0]
    assert len(obs) == 120  # every step's transition is stored, the guide's and the learner's alike
    assert (actions[t < 2] == 1).all() and (t < 2).sum() > 40  # the guide's action (1) at each episode's steps 0 and 1
    assert all((actions[t == step] == 0).any() for step in (2, 3, 4))  # from step h on the learner acts (at random, 0 or 1)
    episodes = read_episodes(run_dir)
    assert (episodes["guided_steps"] == 2).all() and sorted(set(episodes["length"])) == [3, 5]
    summary = json.load(open(os.path.join(run_dir, "summary.json")))
    assert summary["args"]["guide_steps"] is None and summary["curriculum_env_steps"] == 0 and summary["global_step"] == 120
    assert summary["final_100_mean_return"] != summary["final_100_mean_return"]  # NaN: no episode was the student's alone
    # the score is the student alone: eval.csv and summary.json as a PPO run's, its greedy Q-network evaluated, never the guide
    assert sorted(read_evaluations(run_dir)) == [40, 80, 120] and summary["eval_final_return"] is not None
    assert set(summary) >= {"eval_final_return", "eval_final_return_sampled", "eval_last_return", "eval_env_steps"}
    student, _ = load_teacher(train_teacher.snapshot_path(str(tmp_path / "jsrl.pt"), 120))  # the network at the last step
    states = np.array([[t, e] for t in range(5) for e in range(3)], np.float32)
    assert len(evaluated) == 3 and np.allclose(evaluated[-1](states), student(torch.from_numpy(states)).numpy(), atol=1e-6)
    assert not np.allclose(evaluated[-1](states), load_teacher(guide)[0](torch.from_numpy(states)).numpy())


def test_the_random_strategy_draws_h_per_episode_in_0_to_h0_and_evaluates_no_curriculum(tmp_path, monkeypatch):
    monkeypatch.setattr(jump_start, "evaluate_combined", lambda *a: pytest.fail("the random strategy ran a curriculum evaluation"))
    guide = counter_guide(tmp_path / "guide.pt")
    run_dir, obs, actions, _ = counter_run(tmp_path, monkeypatch, "random", teacher=guide, guide_steps=4, jsrl_strategy="random",
                                           jsrl_eval_interval=10)
    rng = np.random.default_rng([1, dqn_jsrl.GUIDE_STEPS_SEED])  # seed 1, Args' default
    episodes = read_episodes(run_dir)
    h = [int(rng.integers(0, 5)) for _ in range(len(episodes_in(obs)))]  # one draw an episode, the unfinished last one's too
    assert set(h) == {0, 1, 2, 3, 4}
    assert episodes["guided_steps"].tolist() == [min(a, b) for a, b in zip(h, episodes["length"])]
    for k, episode in enumerate(episodes_in(obs)):
        assert (actions[episode][:h[k]] == 1).all()  # the guide's first h steps, in the buffer
    assert any((actions[episode][h[k]:] == 0).any() for k, episode in enumerate(episodes_in(obs)))  # then the learner's
    summary = json.load(open(os.path.join(run_dir, "summary.json")))
    assert summary["curriculum_env_steps"] == 0 and "jsrl/combined_return" not in read_updates(run_dir)
    alone = [r for r, g in zip(episodes["return"], episodes["guided_steps"]) if g == 0]  # its h-0 episodes are the student's own
    assert alone and summary["final_100_mean_return"] == pytest.approx(np.mean(alone))


def test_the_curriculum_steps_h_down_and_its_evaluations_are_paid_out_of_the_budget(tmp_path, monkeypatch):
    guide = counter_guide(tmp_path / "guide.pt")
    run_dir, obs, actions, _ = counter_run(tmp_path, monkeypatch, "curriculum", teacher=guide, guide_steps=4, curriculum_stages=2,
                                           jsrl_window=1, jsrl_eval_interval=10, jsrl_eval_episodes=2)
    summary = json.load(open(os.path.join(run_dir, "summary.json")))
    updates = read_updates(run_dir)
    spent = updates["jsrl/curriculum_env_steps"][1]
    assert summary["curriculum_env_steps"] == spent[-1] > 0 and summary["global_step"] + spent[-1] >= 120 > summary["global_step"]
    assert summary["global_step"] + spent[-2] < 120  # it stopped once training and evaluations reached the budget, not before
    assert len(obs) == summary["global_step"] and updates["jsrl/guide_steps"][1][-1] == 0  # Counter's returns hold: 4, 2, 0
    episodes = read_episodes(run_dir)
    assert set(episodes["guided_steps"]) >= {4, 0} and summary["eval_final_return"] is not None


def test_a_q_learners_sampled_evaluation_is_epsilon_greedy_at_its_final_epsilon_not_a_softmax_of_its_q_values(tmp_path):
    from common.evaluate import StudentEvaluator

    evaluator = StudentEvaluator("CartPole-v1", str(tmp_path), None, 0, 2000, seed=0)  # interval 0: no envs, its actor alone
    q_values = lambda obs: np.tile(np.float32([0.0, 0.1]), (len(obs), 1))  # noqa: E731  greedy 1; a softmax picks 0 ~48% of the time
    obs, index = np.zeros((4000, 4), np.float32), np.arange(4000)
    for epsilon in (0.0, 0.2):
        evaluator.epsilon = epsilon
        actions = evaluator.actor(q_values)(obs, index)
        assert (actions[:2000] == 1).all()  # the deterministic half: greedy
        assert abs((actions[2000:] == 0).mean() - epsilon / 2) < 0.03  # sampled: a random action with probability epsilon
    cartpole_run(tmp_path, "dqn", guide_steps=0, end_e=0.07)
    summary = json.load(open(tmp_path / "dqn" / "summary.json"))
    assert summary["eval_sampled_epsilon"] == 0.07 and summary["eval_final_return_sampled"] is not None
