"""benchmarks/sb3_peers.py --algo ppo: SB3's PPO evaluated as ours are, by our evaluator on SB3's policy, where ours are."""

import csv
import json
import os
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import torch

sb3 = pytest.importorskip("stable_baselines3")  # an optional extra: skipped, saying so, on README's install

import ppo_baseline  # noqa: E402
from benchmarks import sb3_peers  # noqa: E402
from common.cli import parse_args  # noqa: E402
from common.evaluate import PERIODIC_EVAL_SEED_OFFSET, StudentEvaluator, read_evaluations  # noqa: E402
from experiments.collect import student_alone_metrics  # noqa: E402
from tests.helpers import run_in_process  # noqa: E402


def eval_layout(folder) -> list:
    """(global_step, mode, episode, seed) of each row of a run's eval.csv: which evaluations, which start states."""
    with open(os.path.join(folder, "eval.csv"), newline="") as f:
        return [(r["global_step"], r["mode"], r["episode"], r["seed"]) for r in csv.DictReader(f)]


def ours(tmp_path, *flags) -> str:
    """The folder of a ppo_baseline.py run (one epoch an update: the evaluations' steps do not depend on it)."""
    ppo_baseline.main(parse_args(ppo_baseline.Args, ["--update-epochs", "1", "--progress-interval", "1e9", "--runs-dir", str(tmp_path),
                                                     "--run-name", "ours", *flags]))
    return str(tmp_path / "ours")


@pytest.mark.slow  # a whole run: SB3's 2048-step rollout and its 10 epochs
def test_an_sb3_ppo_run_writes_eval_csv_and_the_summary_as_ours_do(tmp_path):
    flags = ["--total-timesteps", "1024", "--eval-interval", "512", "--eval-episodes", "2"]
    sb3_peers.main(parse_args(sb3_peers.Args, ["--algo", "ppo", *flags, "--runs-dir", str(tmp_path), "--run-name", "sb3"]))
    folder, our_folder = str(tmp_path / "sb3"), ours(tmp_path, *flags)
    assert eval_layout(folder) == eval_layout(our_folder) and eval_layout(folder)[0][0] == "2048"  # one rollout of SB3's 2048 steps
    with open(os.path.join(folder, "summary.json")) as f, open(os.path.join(our_folder, "summary.json")) as g:
        summary, our_summary = json.load(f), json.load(g)
    assert {k for k in summary if k.startswith("eval_")} == {k for k in our_summary if k.startswith("eval_")}
    deterministic = read_evaluations(folder)[2048]
    assert summary["eval_final_return"] == pytest.approx(deterministic.mean(), abs=1e-3) and summary["eval_env_steps"] > 0
    assert student_alone_metrics(folder, 2048, 200.0)["eval_final_return"] == pytest.approx(summary["eval_final_return"], abs=1e-3)


@pytest.mark.parametrize("env_id", ["LunarLander-v3", "Pendulum-v1"])
def test_our_evaluator_on_sb3s_policy_acts_as_sb3_does_and_leaves_its_training_alone(tmp_path, env_id):
    def trained(evaluator=None):  # 5 rollouts of 64 steps, one update each
        torch.set_num_threads(1)  # both trainings alike: the run of ours between them sets it, and a thread count rounds otherwise
        model = sb3.PPO("MlpPolicy", env_id, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu")
        return model.learn(320, callback=evaluator and sb3_peers.student_callback(evaluator))

    evaluator = StudentEvaluator(env_id, str(tmp_path), SimpleNamespace(add_scalar=lambda *_: None), 100, 1, seed=0)
    model = trained(evaluator)
    evaluator.close()
    evaluations = read_evaluations(str(tmp_path))
    ours_at = read_evaluations(ours(tmp_path, "--total-timesteps", "320", "--num-steps", "64", "--minibatch-size", "64",
                                    "--eval-interval", "100", "--eval-episodes", "1"))
    assert sorted(evaluations) == sorted(ours_at) == [128, 256, 320] and all(len(v) == 1 for v in evaluations.values())

    env = gym.make(env_id)  # the last evaluation's start state, played by SB3's own deterministic action
    obs, _ = env.reset(seed=PERIODIC_EVAL_SEED_OFFSET + 2)
    total, done = 0.0, False
    while not done:
        obs, reward, terminated, truncated, _ = env.step(model.predict(obs, deterministic=True)[0])
        total, done = total + float(reward), terminated or truncated
    assert evaluations[320][0] == pytest.approx(total, abs=1e-3)  # eval.csv keeps 4 decimals

    plain = trained()  # the same training without the evaluation: the same weights, bit for bit
    assert all(torch.equal(a, b) for a, b in zip(model.policy.parameters(), plain.policy.parameters()))
    assert np.array_equal(model.env.envs[0].get_episode_rewards(), plain.env.envs[0].get_episode_rewards())


def test_dqn_and_td3_refuse_the_student_evaluation_flags_in_one_line(capsys):
    code, err = run_in_process(sb3_peers, ["--algo", "dqn", "--eval-interval", "0"], capsys)
    assert code == 2 and err.count("\n") == 1 and "--eval-interval and --eval-episodes are for --algo ppo" in err, err
