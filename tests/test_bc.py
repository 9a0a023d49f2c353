"""ppo_bc.py: the teacher's episodes spent out of the student's budget and logged apart, the clone fitted to its teacher,
--bc-only's evaluation with no PPO, and a pack's seeds as their solo runs."""

import json
import os

import numpy as np
import pytest
import torch

import ppo_baseline
import ppo_bc
from common.checkpoint import load_checkpoint
from common.env import NormalizeObservation, SameStepEnvs
from common.evaluate import load_agent_actor, play_episodes, read_evaluations
from common.metrics import read_episodes, read_updates
from common.networks import NumpyMLP
from tests.helpers import CounterEnv, run_in_process, short_run, tiny_teacher  # noqa: F401  (CounterEnv registers Counter-v0)


def summary(run_dir) -> dict:
    """summary.json, refused if it is not strict JSON (a NaN or an infinity)."""
    with open(f"{run_dir}/summary.json") as f:
        return json.load(f, parse_constant=lambda name: (_ for _ in ()).throw(ValueError(f"{name} in summary.json")))


class RecordingTeacher:
    """Q-values that make action 1 greedy, recording the observations it is shown."""

    def __init__(self):
        self.seen = []

    def __call__(self, obs):
        self.seen.append(obs.copy())
        return np.tile([0.0, 1.0], (len(obs), 1))


def test_the_teacher_plays_whole_episodes_on_raw_observations_and_the_other_envs_are_cut_with_the_last():
    teacher = RecordingTeacher()
    envs = NormalizeObservation(SameStepEnvs("Counter-v0", 2))  # each env: episodes of 5 (truncated), 3 (terminated), 5, ... steps
    raw_obs, actions, episodes = play_episodes(envs, 0, lambda obs: teacher(obs).argmax(-1), 3)
    # both envs end their first episode at step 5 and their second at step 8: the third episode ends there, the fourth with it
    assert [(step, env, length) for step, env, _, length in episodes] == [(4, 0, 5), (4, 1, 5), (7, 0, 3), (7, 1, 3)]
    assert raw_obs.shape == (8, 2, 2) and (actions == 1).all()
    assert raw_obs[:, 0, 0].tolist() == [0, 1, 2, 3, 4, 0, 1, 2]  # the env's own t, not normalised
    assert all(np.array_equal(seen, obs) for seen, obs in zip(teacher.seen, raw_obs))


def test_the_teachers_steps_are_spent_out_of_the_students_budget_and_its_episodes_logged_apart(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tiny_teacher(tmp_path / "teacher.pt")
    run_dir = ppo_bc.main(short_run(ppo_bc.Args, tmp_path, "bc", seed=3, teacher=str(tmp_path / "teacher.pt"), bc_episodes=4,
                                    bc_epochs=2, eval_interval=0))[0]
    result, episodes, updates = summary(run_dir), read_episodes(run_dir), read_updates(run_dir)
    spent = result["bc_teacher_steps"]
    assert 512 < spent < 1024 and result["bc_teacher_episodes"] == 4
    # ceil((1024 - spent) / 512) = 1 rollout, not the baseline's 2, and global_step goes on from the teacher's steps
    assert result["global_step"] == spent + 512 and updates["losses/policy_loss"][0].tolist() == [spent + 512]
    assert len(episodes["return"]) > 0 and (episodes["global_step"] > spent).all() and (episodes["global_step"] <= spent + 512).all()
    scalars = EventAccumulator(run_dir).Reload()
    teacher_steps = [e.step for e in scalars.Scalars("bc/teacher_return")]
    assert len(teacher_steps) == 4 and max(teacher_steps) <= spent
    assert len(scalars.Scalars("charts/episodic_return")) == len(episodes["return"])  # the student's episodes, and only those
    assert [e.step for e in scalars.Scalars("bc/loss")] == [1, 2]


def test_the_clone_agrees_with_its_teacher_on_the_teachers_states_far_above_chance(tmp_path):
    teacher = tiny_teacher(tmp_path / "teacher.pt")
    args = short_run(ppo_bc.Args, tmp_path, "bc", seed=3, teacher=str(tmp_path / "teacher.pt"), bc_episodes=5, bc_only=True,
                     eval_interval=0, save_model=True)
    result = summary(ppo_bc.main(args)[0])
    # the teacher's episodes again, from the same seed: its states and greedy actions, against the saved clone's
    raw_obs, actions, _ = play_episodes(SameStepEnvs("LunarLander-v3"), 3, lambda obs: NumpyMLP(teacher.net)(obs).argmax(-1), 5)
    clone, _ = load_agent_actor(str(tmp_path / "bc" / "agent.pt"))
    with torch.no_grad():
        agreement = (clone(torch.from_numpy(raw_obs.reshape(-1, 8))).argmax(-1).numpy() == actions.reshape(-1)).mean()
    majority = np.bincount(actions.reshape(-1)).max() / actions.size  # always the teacher's commonest action
    assert majority < 0.8 and agreement > 0.95 and agreement > majority + 0.15
    assert abs(agreement - result["bc_agreement"]) < 1e-6 and result["bc_teacher_steps"] == actions.size


def test_bc_only_scores_the_clone_alone_with_no_ppo_update(tmp_path, capsys):
    tiny_teacher(tmp_path / "teacher.pt")
    run_dir = ppo_bc.main(short_run(ppo_bc.Args, tmp_path, "only", seed=3, teacher=str(tmp_path / "teacher.pt"), bc_episodes=3,
                                    bc_epochs=2, bc_only=True, norm_obs=True, eval_interval=512, eval_episodes=2))[0]
    result = summary(run_dir)
    assert "done: final return, student alone" in capsys.readouterr().out
    spent = result["bc_teacher_steps"]
    assert result["global_step"] == spent and result["episodes"] == 0 and result["final_100_mean_return"] is None
    assert read_updates(run_dir) == {} and len(read_episodes(run_dir)["return"]) == 0  # no rollout, no update
    # the clone evaluated on a full run's schedule: the steps and start states of the baseline's evaluations, as it is ranked with
    baseline = ppo_baseline.main(short_run(ppo_baseline.Args, tmp_path, "base", seed=3, eval_interval=512, eval_episodes=2))[0]
    evaluations = read_evaluations(run_dir)
    assert sorted(evaluations) == sorted(read_evaluations(baseline)) == [512, 1024]
    seeds = [[row.split(",")[:4] for row in open(os.path.join(d, "eval.csv")).read().splitlines()[1:]] for d in (run_dir, baseline)]
    assert seeds[0] == seeds[1]  # step, mode, episode and env seed, row by row
    assert result["eval_final_return"] == pytest.approx(np.concatenate(list(evaluations.values())).mean(), abs=1e-4)


def test_a_pack_of_two_seeds_clones_and_scores_as_the_two_solo_runs(tmp_path):
    tiny_teacher(tmp_path / "teacher.pt")
    flags = dict(teacher=str(tmp_path / "teacher.pt"), bc_episodes=2, bc_epochs=3, bc_only=True, eval_episodes=2, save_model=True)
    ppo_bc.main(short_run(ppo_bc.Args, tmp_path, "pack{seed}", seeds=(3, 5), **flags))
    for seed in (3, 5):
        ppo_bc.main(short_run(ppo_bc.Args, tmp_path, f"solo{seed}", seed=seed, **flags))
        pack, solo = tmp_path / f"pack{seed}", tmp_path / f"solo{seed}"
        assert (pack / "eval.csv").read_text() == (solo / "eval.csv").read_text()
        weights = [load_checkpoint(str(d / "agent.pt"), "agent")["state_dict"] for d in (pack, solo)]
        assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
        assert {k: v for k, v in summary(pack).items() if k.startswith("bc_") and k != "bc_seconds"} == \
               {k: v for k, v in summary(solo).items() if k.startswith("bc_") and k != "bc_seconds"}
    assert summary(tmp_path / "pack3")["bc_teacher_steps"] != summary(tmp_path / "pack5")["bc_teacher_steps"]


@pytest.mark.parametrize("total, rollouts", [(900, {3: 2, 5: 1}), (300, {3: 1, 5: 0})])
def test_a_packed_seed_whose_teacher_spent_more_stops_sooner_as_its_solo_run(tmp_path, total, rollouts):
    """Seed 3's teacher spends 225 steps, seed 5's 395: of 900, 2 rollouts of 512 for seed 3 and 1 for seed 5 (of 300: 1 and
    none, its clone evaluated alone), in the pack as alone; their first rollouts are their solo runs' (after an update a pack
    may round otherwise, see common/seeds.py)."""
    tiny_teacher(tmp_path / "teacher.pt")
    flags = dict(teacher=str(tmp_path / "teacher.pt"), bc_episodes=2, bc_epochs=3, total_timesteps=total, eval_interval=256,
                 eval_episodes=1)
    ppo_bc.main(short_run(ppo_bc.Args, tmp_path, "pack{seed}", seeds=(3, 5), **flags))
    for seed, n_rollouts in rollouts.items():
        ppo_bc.main(short_run(ppo_bc.Args, tmp_path, f"solo{seed}", seed=seed, **flags))
        pack, solo = summary(tmp_path / f"pack{seed}"), summary(tmp_path / f"solo{seed}")
        assert pack["global_step"] == solo["global_step"] == solo["bc_teacher_steps"] + n_rollouts * 512
        assert pack["bc_teacher_steps"] == solo["bc_teacher_steps"] and pack["bc_agreement"] == solo["bc_agreement"]
        folders = [str(tmp_path / f"{kind}{seed}") for kind in ("pack", "solo")]
        updated, evaluated = [read_updates(d).get("losses/policy_loss", [[]])[0] for d in folders], [read_evaluations(d) for d in folders]
        assert list(updated[0]) == list(updated[1]) and len(updated[0]) == n_rollouts  # at the same env steps
        assert sorted(evaluated[0]) == sorted(evaluated[1]) and len(evaluated[0]) > 0
        packed, alone = (read_episodes(d) for d in folders)
        first = alone["global_step"] <= solo["bc_teacher_steps"] + 512
        assert np.array_equal(packed["return"][: first.sum()], alone["return"][first]) and (first.sum() > 0) == (n_rollouts > 0)


def test_bad_bc_flags_are_refused_in_one_line_before_anything_is_written(tmp_path, capsys):
    for argv, message in ((["--bc-episodes", "-1"], "error: --bc-episodes must be >= 0, not -1"),
                          (["--bc-lr", "0"], "error: --bc-lr must be > 0"),
                          (["--bc-only", "--bc-episodes", "0"], "error: --bc-only scores a clone of the teacher's episodes")):
        code, err = run_in_process(ppo_bc, [*argv, "--runs-dir", str(tmp_path / "runs")], capsys)
        assert code == 2 and err.strip().count("\n") == 0 and err.startswith(message), err
    assert not (tmp_path / "runs").exists()


# ------------------------------------------------------------------ continuous actions: ppo_bc_continuous.py


def test_continuous_bc_with_no_episodes_is_ppo_continuous_run_for_run_and_with_some_is_not(tmp_path):
    import ppo_bc_continuous
    import ppo_continuous
    from tests.helpers import tiny_critic_teacher

    tiny_critic_teacher(tmp_path / "teacher.pt")
    base = ppo_continuous.main(short_run(ppo_continuous.Args, tmp_path, "base", seed=3, eval_interval=0, save_model=True))[0]
    runs = {n: ppo_bc_continuous.main(short_run(ppo_bc_continuous.Args, tmp_path, f"bc{n}", seed=3, eval_interval=0, save_model=True,
                                                teacher=str(tmp_path / "teacher.pt"), bc_episodes=n, bc_epochs=2))[0] for n in (0, 1)}
    weights = {name: torch.load(f"{d}/agent.pt", weights_only=True)["state_dict"] for name, d in (("base", base), *runs.items())}
    assert np.array_equal(read_episodes(base)["return"], read_episodes(runs[0])["return"])
    assert all(torch.equal(weights["base"][k], weights[0][k]) for k in weights["base"])  # the update too, bit for bit
    assert not all(torch.equal(weights["base"][k], weights[1][k]) for k in weights["base"])
    assert summary(runs[1])["global_step"] == summary(runs[1])["bc_teacher_steps"] + 1024  # its steps out of the budget, then 2 rollouts


def test_the_continuous_clone_fits_its_teachers_actions_in_the_envs_box(tmp_path):
    import ppo_bc_continuous
    from tests.helpers import tiny_critic_teacher

    teacher = tiny_critic_teacher(tmp_path / "teacher.pt", env_id="Pendulum-v1", obs_dim=3, act_dim=1)  # its box: [-2, 2]
    result = summary(ppo_bc_continuous.main(short_run(ppo_bc_continuous.Args, tmp_path, "bc", env_id="Pendulum-v1", seed=3,
                                                      teacher=str(tmp_path / "teacher.pt"), bc_episodes=2, bc_epochs=200, bc_only=True,
                                                      norm_obs=False, eval_interval=0, save_model=True))[0])
    to_env = lambda action: -2.0 + (action + 1.0) * 2.0  # noqa: E731  [-1, 1] -> [-2, 2]
    actor = NumpyMLP(teacher.actor.net)
    raw_obs, actions, _ = play_episodes(SameStepEnvs("Pendulum-v1", continuous=True), 3, lambda obs: to_env(actor(obs)), 2)  # again
    assert actions.shape == (400, 1, 1) and np.abs(actions).max() <= 2.0 and actions.std() > 0.05  # the teacher's, in the box
    clone, _ = load_agent_actor(str(tmp_path / "bc" / "agent.pt"))
    with torch.no_grad():
        error = np.abs(clone(torch.from_numpy(raw_obs.reshape(-1, 3))).numpy() - actions.reshape(-1, 1)).mean()
    untrained = np.abs(actions - actions.mean()).mean()  # the best constant's error, roughly
    assert error < 0.2 * untrained and abs(error - result["bc_abs_error"]) < 1e-5
    assert result["global_step"] == result["bc_teacher_steps"] == 400 and result["episodes"] == 0
