"""The MiniGrid and MuJoCo suites: their cells as planned (two teachers a task, the students' settings), refused in one line
without their extra, and each run tiny end to end (with its extra)."""

import importlib.util
import json
import os

import numpy as np
import pytest

import reproduce
from common import cli
from experiments import suites
from tests.helpers import ROOT, run_in_process, run_script


def planned(suite: str, *argv) -> list:
    args = cli.parse_args(reproduce.Args, ["--suite", suite, *argv])
    suites.resolve_suite(args)
    args.tuned = {}
    return suites.plan_cells(args)


@pytest.mark.parametrize("suite", ["minigrid", "mujoco"])
def test_each_task_has_its_shipped_and_its_mid_teacher_committed_and_tested(suite):
    for task in suites.SUITE_TASKS[suite]:
        teachers = {c.teacher_file for c in planned(suite) if c.task == task and c.teacher_file}
        assert teachers == {suites.shipped_teacher(task), suites.mid_teacher(task)}, task.env_id
        tests = {}
        for path in teachers:
            assert os.path.exists(os.path.join(ROOT, path)), path
            with open(os.path.join(ROOT, path[:-3] + ".json")) as f:
                tests[path] = json.load(f)["evaluation"]
        strong, mid = tests[suites.shipped_teacher(task)], tests[suites.mid_teacher(task)]
        assert mid["mean_return"] < strong["mean_return"] and strong["episodes"] == mid["episodes"] == 100, task.env_id


@pytest.mark.parametrize("suite", ["minigrid", "mujoco"])
def test_each_mid_teacher_is_the_snapshot_nearest_halfway_from_random_to_the_shipped_teacher(suite):
    import glob
    import re

    with open(os.path.join(ROOT, "results", "random_baselines.json")) as f:
        random = json.load(f)["tasks"]
    for task in suites.SUITE_TASKS[suite]:
        with open(os.path.join(ROOT, suites.shipped_teacher(task)[:-3] + ".json")) as f:
            halfway = (random[task.env_id]["mean"] + json.load(f)["evaluation"]["mean_return"]) / 2
        tests = {}
        for folder in ("teachers", os.path.join("results", "teacher_snapshots")):
            for path in glob.glob(os.path.join(ROOT, folder, f"{task.env_id}_step*.json")):
                with open(path) as f:
                    tests[int(re.search(r"_step(\d+)\.json$", path).group(1))] = json.load(f)["evaluation"]["mean_return"]
        assert len(tests) >= 3 and min(tests, key=lambda step: abs(tests[step] - halfway)) == suites.MID_TEACHER_STEPS[task.env_id]


def test_the_minigrid_suite_runs_prm_and_kickstarting_with_both_teachers_and_prm_at_two_weights():
    cells = planned("minigrid")
    for task in suites.MINIGRID:
        keys = {c.key for c in cells if c.task == task}
        step = suites.MID_TEACHER_STEPS[task.env_id]
        assert {"ppo", "prm", "prm__alpha0.1", f"prm__step{step}", f"kickstart__step{step}", "hurl", "bc", "jsrl-random"} <= keys
        assert all(c.steps == 200_000 and c.command(1)[-4:] == list(suites.EVAL_FLAGS) for c in cells)


def test_every_mujoco_student_runs_at_cleanrls_continuous_settings_and_is_evaluated_every_25k():
    cells = planned("mujoco")
    assert {c.steps for c in cells} == {300_000}
    for cell in cells:
        command = cell.command(7)
        assert command[0].endswith("_continuous.py") and "--anneal-lr" in command and "--clip-vloss" in command
        assert command[command.index("--ent-coef") + 1] == "0" and command[command.index("--vf-coef") + 1] == "0.25"
        assert command.count("--eval-interval") == 1 and command[command.index("--eval-interval") + 1] == "25000"
    keys = {c.key for c in cells}
    assert {"prm__alpha0.01__regret-normalize__300k", "hurl__300k", "kickstart__300k", "bc__300k"} <= keys
    for task in suites.MUJOCO:  # kickstarting with both teachers, as on MiniGrid
        assert f"kickstart__step{suites.MID_TEACHER_STEPS[task.env_id]}__300k" in {c.key for c in cells if c.task == task}
    assert planned("paper")[0].command(7)[-4:] == list(suites.EVAL_FLAGS)  # the other suites' runs are as they were


def test_a_method_with_no_continuous_script_is_refused_on_mujoco(capsys):
    code, err = run_in_process(reproduce, ["--suite", "mujoco", "--methods", "ppo", "jsrl", "--report-only"], capsys)
    assert code == 2 and "jsrl has no continuous-action script" in err  # (--report-only: were it not refused, nothing would run)


@pytest.mark.parametrize("suite, module", [("minigrid", "minigrid"), ("mujoco", "mujoco")])
def test_a_suite_without_its_extra_is_refused_in_one_line_before_any_run(suite, module, tmp_path):
    if importlib.util.find_spec(module) is not None:
        pytest.skip(f"{module} is installed")
    result = run_script("reproduce.py", "--suite", suite, "--runs-dir", str(tmp_path / "runs"), "--out-dir", str(tmp_path / "out"))
    assert result.returncode == 2 and f"pip install -e .[{module}]" in result.stderr and len(result.stderr.splitlines()) == 1
    assert not (tmp_path / "runs").exists()


@pytest.mark.slow
@pytest.mark.parametrize("suite, module", [("minigrid", "minigrid"), ("mujoco", "mujoco")])
def test_a_tiny_suite_ranks_its_students_and_sets_the_mid_teacher_beside_them(suite, module, tmp_path, monkeypatch):
    pytest.importorskip(module)
    monkeypatch.setattr(suites, "EVAL_EPISODES", 2)  # CI's time: an untrained HalfCheetah runs 1,000 steps an episode
    if suite == "minigrid":  # CI's time: two of its tasks, PRM at alpha 1 only (the plan's own test checks every cell)
        monkeypatch.setitem(suites.SUITE_TASKS, "minigrid", suites.SUITE_TASKS["minigrid"][:2])
        monkeypatch.setattr(suites, "SPARSE_ALPHAS", ())
        monkeypatch.setitem(suites.TEACHER_TARGET, "minigrid", 1.01)  # above every teacher: each is named short of it
    args = reproduce.Args(suite=suite, methods=("ppo", "prm"), seeds=(1, 2), total_timesteps=1024, workers=2, seeds_per_process=2,
                          runs_dir=str(tmp_path / "runs"), out_dir=str(tmp_path / "out"), bootstrap_resamples=100)
    rows = reproduce.main(args)
    report = (tmp_path / "out" / "report.md").read_text()
    assert "missing run" not in report and len(rows) == len(suites.plan_runs(args))
    assert "## The student alone, ranked" in report and "## Across the tasks" in report
    for task in suites.SUITE_TASKS[suite]:
        assert f"`{suites.mid_teacher(task)}`" in report and f"| {task.name} | {suites.method_label('prm', task)}, mid teacher |" in report
    if suite == "mujoco":  # the budget's reason: the grid's cost at the field's steps, from the per-step cost measured
        with open(os.path.join(suites.ROOT, suites.SPEED_ENVS)) as f:
            measured = json.load(f)["headline"]
        runs, (field_steps, _) = suites.plan_runs(args), suites.FIELD_STEPS["mujoco"]
        hours = sum(measured[run.cell.task.env_id]["ppo_cpu_per_1k"] * field_steps / 1000 for run in runs) / 3600
        assert f"this grid's {len(runs)} runs would take {hours:.1f} CPU-hours at {field_steps:,}" in report
        assert f"- left out: {suites.METHODS['jsrl-random'].label} (" in report  # the method it cannot run, named
    else:  # its cost at its own budget, from its runs' CPU seconds an env step (a pack's CPU once), and its teachers short of target
        import csv

        with open(tmp_path / "out" / "runs.csv", newline="") as f:
            packs = {(r["cell"], r["task"], r["seeds_in_process"], r["seconds"]): r for r in csv.DictReader(f)}
        cpu, steps = sum(float(r["cpu_seconds"]) for r in packs.values()), sum(int(r["student_env_steps"]) * 2 for r in packs.values())
        hours = cpu / steps * 1024 * len(suites.plan_runs(args)) / 3600
        assert f"this grid's {len(rows)} runs take {hours:.1f} CPU-hours" in report, report.splitlines()[11]
        for task in suites.SUITE_TASKS["minigrid"]:
            assert f"{task.name}'s solves 1.00 after" in report.split("Short of the solved rate of 1.01")[1].splitlines()[0]


def test_the_families_score_a_run_from_the_random_policy_0_to_the_shipped_teacher_1(tmp_path, monkeypatch, capsys):
    from experiments import families

    monkeypatch.setattr(families, "ROOT", str(tmp_path))
    (tmp_path / "teachers").mkdir()
    (tmp_path / "teachers" / "MountainCar-v0.json").write_text(json.dumps({"evaluation": {"mean_return": -100.0}}))
    (tmp_path / "results" / "sparse").mkdir(parents=True)
    finals = {"ppo": (-200.0, -100.0, -150.0, -150.0), "prm": (-120.0, -110.0, -100.0, -100.0)}
    rows = [f"MountainCar-v0,{m},{x}" for m, xs in finals.items() for x in xs] + ["MountainCar-v0,prm__alpha0.1,-200.0"]
    (tmp_path / "results" / "sparse" / "runs.csv").write_text("task,cell,eval_final_return\n" + "\n".join(rows) + "\n")
    scores = families.task_scores("sparse", suites.MOUNTAIN_CAR, {"MountainCar-v0": -200.0})
    assert set(scores) == {"ppo", "prm"} and list(scores["ppo"]) == [0.0, 1.0, 0.5, 0.5] and list(scores["prm"]) == [0.8, 0.9, 1.0, 1.0]
    assert families.task_scores("sparse", suites.ACROBOT, {}) == {}  # no runs: not yet run, and no teacher read
    (tmp_path / "results" / "sparse" / "values.json").write_text(json.dumps({"runs_planned": 9, "runs_finished": 8}))
    assert families.task_scores("sparse", suites.MOUNTAIN_CAR, {"MountainCar-v0": -200.0}) == {}  # a grid still running: none yet
    assert families.unfinished("sparse") == "8 of 9 runs"
    (tmp_path / "results" / "sparse" / "values.json").write_text(json.dumps({"runs_planned": 9, "runs_finished": 9}))
    assert set(families.task_scores("sparse", suites.MOUNTAIN_CAR, {"MountainCar-v0": -200.0})) == {"ppo", "prm"}
    values = {}
    rows = families.aggregate_rows({"MountainCar-v0": scores, "Acrobot-v1": {}}, 200, values, "sparse")
    assert [r[0] for r in rows] == [suites.METHODS["prm"].label, suites.METHODS["ppo"].label]  # the highest IQM first
    assert values["sparse:ppo"].startswith("0.50 [") and values["sparse:prm"].startswith("0.95 [")


def test_a_method_a_suite_names_left_out_is_a_method_it_does_not_run():
    for suite, left_out in suites.SUITE_LEFT_OUT.items():
        assert set(left_out) <= set(suites.METHODS) and not set(left_out) & set(suites.SUITE_METHODS[suite]), suite


def test_a_continuous_familys_rows_carry_the_continuous_names_a_mixed_ones_the_discrete():
    from experiments import families

    scores = np.linspace(0.0, 1.0, 5)
    continuous = families.aggregate_rows({"Hopper-v5": {"prm": scores}, "HalfCheetah-v5": {"prm": scores}}, 100, {}, "c")
    mixed = families.aggregate_rows({"Hopper-v5": {"prm": scores}, "LunarLander-v3": {"prm": scores}}, 100, {}, "m")
    assert continuous[0][0] == suites.CONTINUOUS_LABELS["prm"] and mixed[0][0] == suites.METHODS["prm"].label
