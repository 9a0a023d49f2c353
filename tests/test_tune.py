"""tune.py: the search spaces against the scripts' flags, the objective against experiments.collect, the local loop's pruning,
failures, stops and resume (on fake runs, then on real tiny ones), refusals, and the Ray Tune path on a local Ray cluster."""

import csv
import glob
import importlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import tune
from common import cli
from common.evaluate import read_evaluations
from experiments.collect import pooled_finals
from experiments.suites import EVAL_FLAGS, METHODS
from tests.helpers import ROOT, run_in_process, run_pids, run_script

TINY = ["--total-timesteps", "512", "--script-flags=--num-steps 256 --eval-episodes 2"]


def write_eval(folder, evaluations: dict, sampled_offset=1000.0):
    """An eval.csv with these deterministic returns ({global_step: [returns]}) and sampled ones that must not be read."""
    os.makedirs(folder, exist_ok=True)
    with open(os.path.join(folder, "eval.csv"), "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["global_step", "mode", "episode", "seed", "return", "length"])
        for step, returns in evaluations.items():
            for mode, offset in (("deterministic", 0.0), ("sampled", sampled_offset)):
                for k, value in enumerate(returns):
                    writer.writerow([step, mode, k + 1, 3_000_000 + k, f"{value + offset:.4f}", 100])


# ------------------------------------------------------------------ the spaces and the objective


def test_the_tuning_suite_runs_each_best_trial_as_tune_ran_it_beside_the_defaults_and_refuses_a_missing_study(tmp_path, monkeypatch):
    import reproduce
    from experiments import studies, suites

    best = {"ppo": {"learning-rate": 1e-3, "ent-coef": 0.02}, "prm": {"alpha": 2.5}, "pbrs": {"alpha": 0.5},
            "kickstart": {"kick-coef": 1.5, "kick-decay-fraction": 0.4, "teacher-temperature": 0.05},
            "qdagger": {"kick-coef": 3.0, "teacher-temperature": 0.1},
            "jsrl": {"jsrl-tolerance": 0.1, "curriculum-stages": 7, "guide-steps": 50, "jsrl-eval-episodes": 3},
            "hurl": {"hurl-lambda0": 0.8, "hurl-schedule-fraction": 2.0}, "bc": {"bc-episodes": 7, "bc-epochs": 30, "bc-lr": 2e-3},
            "jsrl-random": {"guide-steps": 150}}
    plan = {"seeds": [11, 12], "steps": 200_000, "env_id": "LunarLander-v3"}
    for method, params in best.items():
        (tmp_path / f"{method}.json").write_text(json.dumps({"best": {"params": params, "value": 1.0}, "trials": [{"params": params}],
                                                             "plan": plan}))
    monkeypatch.setitem(suites.SUITE_OUT, "tuning", str(tmp_path))  # the suite reads tune.py's summaries from its own folder
    args = cli.parse_args(reproduce.Args, ["--suite", "tuning", "--out-dir", str(tmp_path), "--report-only"])
    reproduce.check_args(args)
    cells = suites.plan_cells(args)
    methods = suites.SUITE_METHODS["tuning"]  # SB3's PPO, a peer with no space, at its defaults only
    assert set(best) == set(methods) - {"sb3-ppo"} and len(cells) == len(methods) + len(best)
    assert [c.key for c in cells[:len(methods)]] == list(methods)  # the defaults: the paper suite's runs
    tuned = dict(zip([m for m in methods if m in best], cells[len(methods):]))
    for method, cell in tuned.items():
        plan = dict(method=method, env_id="LunarLander-v3", steps=200_000, seeds=[7], extra=[])
        assert cell.command(7) == tune.trial_command(plan, best[method], [7]) and cell.label.endswith(", tuned")
    assert tuned["prm"].alpha == 2.5 and tuned["pbrs"].alpha == 0.5 and "--score" in tuned["pbrs"].command(7)
    assert "--kick-coef" in tuned["kickstart"].command(7) and "--learning-rate" in tuned["ppo"].command(7)
    assert tuned["qdagger"].command(7)[1:3] == ["--kick-schedule", "qdagger"]
    narrower = {"best": {"params": {"jsrl-tolerance": 0.1}}, "trials": [{"params": {"jsrl-tolerance": 0.1}}], "plan": plan}
    (tmp_path / "jsrl.json").write_text(json.dumps(narrower))  # a study of another space than today's is not today's tuned config
    with pytest.raises(cli.UserError, match="jsrl.json searched jsrl-tolerance, not today's space of jsrl"):
        studies.load_tuned(args)
    (tmp_path / "jsrl.json").write_text(json.dumps({"best": {"params": best["jsrl"]}, "trials": [{"params": best["jsrl"]}] * 2,
                                                    "plan": plan}))
    with pytest.raises(cli.UserError, match="differ in trials, seeds, steps or task: ppo: 1 trials.*jsrl: 2 trials"):
        studies.load_tuned(args)
    stopped = {"params": best["jsrl"], "state": "STOPPED"}  # a trial a session's end stopped is run again: it is not counted
    (tmp_path / "jsrl.json").write_text(json.dumps({"best": {"params": best["jsrl"]}, "trials": [stopped, {"params": best["jsrl"]}],
                                                    "plan": {"seeds": [11, 12], "steps": 200_000, "env_id": "LunarLander-v3"}}))
    assert studies.load_tuned(args)["jsrl"] == best["jsrl"]
    os.remove(tmp_path / "jsrl.json")
    with pytest.raises(cli.UserError, match="jsrl.json is missing: python tune.py --method jsrl"):
        studies.load_tuned(args)


@pytest.mark.parametrize("method", sorted(tune.SPACES))
def test_every_flag_of_a_search_space_is_a_flag_of_its_script_and_in_its_range(method):
    pytest.importorskip("optuna")
    module = importlib.import_module(METHODS[method].command[0][: -len(".py")])
    plan = dict(method=method, env_id="LunarLander-v3", steps=512, seeds=[1], extra=[])
    space = tune.distributions(method)
    assert set(space) == set(tune.SPACES[method])
    for corner in (0, 1):  # each flag at its low end, then at its high end
        params = {flag: (d.low, d.high)[corner] for flag, d in space.items()}
        command = tune.trial_command(plan, params, [1])
        assert command[0] == METHODS[method].command[0] and command[1:len(METHODS[method].command)] == list(METHODS[method].command[1:])
        args = cli.parse_args(module.Args, command[1:])  # an unknown flag exits 2 here
        module.check_args(args)  # and a value out of the script's range raises here
        for flag, value in params.items():
            assert getattr(args, flag.replace("-", "_")) == pytest.approx(value), flag
        assert args.threads == 1 and (args.eval_interval, args.eval_episodes) == (int(EVAL_FLAGS[1]), int(EVAL_FLAGS[3]))
        if METHODS[method].uses_teacher:
            assert args.teacher == "teachers/LunarLander-v3.pt"


def test_the_objective_is_the_mean_over_seeds_of_pooled_finals_of_the_deterministic_evaluations(tmp_path):
    a, b = str(tmp_path / "a"), str(tmp_path / "b")
    write_eval(a, {1024: [1.0, 2.0], 2048: [3.0, 5.0], 3072: [7.0], 4096: [9.0, 11.0]})
    write_eval(b, {1024: [-10.0], 2048: [20.0, 40.0]})
    by_hand = ((3 + 5 + 7 + 9 + 11) / 5 + (-10 + 20 + 40) / 3) / 2  # the last 3 evaluations' episodes; b has only 2
    expected = np.mean([pooled_finals(read_evaluations(folder, "deterministic"))[-1] for folder in (a, b)])
    assert tune.objective([a, b]) == pytest.approx(by_hand) == pytest.approx(expected)
    assert tune.objective([a]) == pytest.approx(7.0)
    with pytest.raises(ValueError, match="no deterministic evaluation"):
        tune.objective([a, str(tmp_path / "empty")])


# ------------------------------------------------------------------ refusals


@pytest.mark.parametrize("argv, says", [
    (["--method", "sac"], "unknown method 'sac'; tune.py searches ppo, prm, pbrs, kickstart, qdagger, jsrl, hurl"),
    (["--n-trials", "0"], "--n-trials must be > 0"),
    (["--seeds", "1", "1"], "--seeds must be distinct and not empty"),
    (["--seeds"], "seeds"),
    (["--storage", "postgresql://host/db"], "--storage must be a sqlite file"),
    (["--storage", "sqlite:///"], "--storage must be a sqlite file"),
    (["--storage", "sqlite:///:memory:"], "--storage must be a sqlite file"),
    (["--script-flags=--seed 3"], "--script-flags must not give --seed"),
    (["--script-flags=--alpha=2"], "--script-flags must not give --alpha"),
    (["--method", "ppo", "--script-flags=--learning_rate 1e-3"], "--script-flags must not give --learning_rate"),
    (["--env-id", "Nope-v0"], "prm needs the teacher teachers/Nope-v0.pt, which is missing"),
    (["--workers", "0"], "--workers must be > 0"),
])
def test_a_bad_flag_is_refused_in_one_line_before_anything_is_written(argv, says, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(tune, "main", lambda args: pytest.fail("a refused command ran"))
    code, err = run_in_process(tune, ["--runs-dir", str(tmp_path / "runs"), *argv], capsys)
    assert code == 2 and err.startswith("error: ") and err.count("\n") == 1 and says in err, err
    assert not (tmp_path / "runs").exists()


def test_a_missing_extra_is_refused_naming_it(tmp_path, capsys, monkeypatch):
    """Each extra missing alone, the others there (installed or not: README's install has none of them)."""
    real = importlib.util.find_spec
    monkeypatch.setattr(tune, "main", lambda args: pytest.fail("a refused command ran"))
    extras = ("optuna", "ray", "ray.tune")
    for missing, argv in (("optuna", []), ("ray", ["--ray", "127.0.0.1:1"])):
        monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a, m=missing: None if name == m else (
            real(name, *a) or (importlib.machinery.ModuleSpec(name, None) if name in extras else None)))
        code, err = run_in_process(tune, ["--runs-dir", str(tmp_path / "runs"), *argv], capsys)
        assert code == 2 and f"needs {missing}: pip install -e .[tune] (nothing was run)" in err and err.count("\n") == 1, err
    assert not (tmp_path / "runs").exists()


def test_a_storage_in_use_and_a_study_made_otherwise_are_refused(tmp_path, capsys):
    optuna = pytest.importorskip("optuna")
    db = tmp_path / "s.db"
    lock = tune.lock_storage(str(db))
    try:
        code, err = run_in_process(tune, ["--storage", f"sqlite:///{db}", "--runs-dir", str(tmp_path / "runs"), "--n-trials", "1",
                                          "--seeds", "1", *TINY], capsys)
        assert code == 2 and "is in use by another tune.py" in err, err
    finally:
        lock.close()
    study = optuna.create_study(storage=f"sqlite:///{db}", study_name="mine", direction="maximize")
    extra = ["--num-steps", "256", "--eval-episodes", "2"]
    study.set_user_attr("plan", dict(method="prm", env_id="LunarLander-v3", steps=512, seeds=[1, 2], extra=extra))
    code, err = run_in_process(tune, ["--storage", f"sqlite:///{db}", "--study-name", "mine", "--seeds", "1", "--n-trials", "1", *TINY,
                                      "--runs-dir", str(tmp_path / "runs")], capsys)
    assert code == 2 and "study mine in" in err and "seeds [1, 2] (now [1])" in err and "give another --study-name" in err, err
    assert len(optuna.load_study(study_name="mine", storage=f"sqlite:///{db}").trials) == 0
    # the same settings over another search space: its trials are not this space's, so it is not resumed
    other = optuna.create_study(storage=f"sqlite:///{db}", study_name="narrow", direction="maximize")
    other.set_user_attr("plan", dict(method="prm", env_id="LunarLander-v3", steps=512, seeds=[1], extra=extra,
                                     space={"alpha": ["log", 0.1, 1.0]}))
    code, err = run_in_process(tune, ["--storage", f"sqlite:///{db}", "--study-name", "narrow", "--seeds", "1", "--n-trials", "1", *TINY,
                                      "--runs-dir", str(tmp_path / "runs")], capsys)
    assert code == 2 and "space {'alpha': ['log', 0.1, 1.0]} (now {'alpha': ['log', 0.01, 10.0]})" in err, err


# ------------------------------------------------------------------ the local loop on fake runs: pruning, failure, stop, resume


class FakeProc:
    def __init__(self, code=0, running=False):
        self.returncode, self.running, self.pid = code, running, None

    def poll(self):
        return None if self.running else self.returncode


def fake_start_job(stop_at=None):
    """start_job without a process: a run's final return is 100 * lr / 1e-4 + its seed (0 if lr < 1e-4); an ent-coef above
    0.05 exits 1. stop_at=(trial number, seed): that run hangs and a stop is asked for, as by Ctrl-C."""

    def start(job, runs_dir):
        run = job.runs[0]
        lr, ent = (float(run.command[run.command.index(flag) + 1]) for flag in ("--learning-rate", "--ent-coef"))
        folder = run.folder(runs_dir)
        if stop_at == (int(run.name[len("trial"):run.name.index("__")]), run.seed):
            cli._stop_requested = True
            return FakeProc(running=True)
        write_eval(folder, {512: [0.0 if lr < 1e-4 else 100 * lr / 1e-4 + run.seed]})
        if ent <= 0.05:  # a run that succeeds writes its summary last
            (Path(folder) / "summary.json").write_text("{}")
        return FakeProc(1 if ent > 0.05 else 0)

    return start


def test_the_local_loop_prunes_on_seeds_fails_a_trial_and_goes_on_and_resumes(tmp_path, capsys, monkeypatch):
    optuna = pytest.importorskip("optuna")
    stopped_procs = []
    monkeypatch.setattr(tune, "start_job", fake_start_job())
    monkeypatch.setattr(tune, "stop_runs", lambda procs, grace: stopped_procs.extend(procs))
    storage = f"sqlite:///{tmp_path / 'fake.db'}"
    name = "ppo__CartPole-v1__512"
    study = optuna.create_study(storage=storage, study_name=name, direction="maximize")
    for lr, ent in ((3e-4, 0.01), (5e-4, 0.01), (1e-5, 0.01), (3e-4, 0.09)):  # good, better, bad (pruned), failing
        study.enqueue_trial({"learning-rate": lr, "ent-coef": ent})
    argv = ["--method", "ppo", "--env-id", "CartPole-v1", "--seeds", "1", "2", "--total-timesteps", "512", "--workers", "1",
            "--storage", storage, "--runs-dir", str(tmp_path / "runs"), "--out", str(tmp_path / "summary.json")]
    code, out, err = run_in_process(tune, [*argv, "--n-trials", "4"], capsys, with_stdout=True)
    assert code == 0, err
    trials = optuna.load_study(study_name=name, storage=storage).trials
    assert [t.state.name for t in trials] == ["COMPLETE", "COMPLETE", "PRUNED", "FAIL"]
    assert trials[0].value == pytest.approx(301.5) and trials[0].intermediate_values == {1: pytest.approx(301), 2: pytest.approx(301.5)}
    assert trials[2].intermediate_values == {1: 0.0}  # below the median of the two finished trials after one seed: not run further
    assert os.listdir(tmp_path / "runs" / name) and not (tmp_path / "runs" / name / "trial0002__seed2").exists()
    assert "seed 1 failed (exit 1); its log:" in trials[3].user_attrs["error"] and "trial 3 failed: seed 1 failed (exit 1)" in out
    assert "best: trial 1, 501.50" in out and "--learning-rate 0.0005" in out
    summary = json.load(open(tmp_path / "summary.json"))
    assert summary["best"]["number"] == 1 and summary["best"]["params"] == {"learning-rate": 5e-4, "ent-coef": 0.01}
    assert [t["state"] for t in summary["trials"]] == ["COMPLETE", "COMPLETE", "PRUNED", "FAIL"]
    assert summary["best"]["command"].startswith("python ppo_baseline.py --seeds 1 2 --total-timesteps 512 --threads 1")

    # a stop during trial 4's second seed: its run is stopped, the trial marked stopped; a rerun makes up for it
    monkeypatch.setattr(tune, "start_job", fake_start_job(stop_at=(4, 2)))
    study.enqueue_trial({"learning-rate": 6e-4, "ent-coef": 0.01})  # above the median after one seed: not pruned
    code, err = run_in_process(tune, [*argv, "--n-trials", "5"], capsys)
    assert code == 130 and err == "error: stopped\n" and len(stopped_procs) == 1
    study = optuna.load_study(study_name=name, storage=storage)
    assert study.trials[4].state.name == "FAIL" and study.trials[4].intermediate_values == {1: pytest.approx(601)}
    assert study.user_attrs["stopped"] == [4] and len(tune.counted(study)) == 4
    monkeypatch.setattr(tune, "start_job", fake_start_job())
    study.enqueue_trial({"learning-rate": 7e-4, "ent-coef": 0.01})
    code, out, err = run_in_process(tune, [*argv, "--n-trials", "5"], capsys, with_stdout=True)
    assert code == 0 and "4 of 5 trials done; running 1" in out and "best: trial 5, 701.50" in out, err
    assert [t.state.name for t in optuna.load_study(study_name=name, storage=storage).trials][4:] == ["FAIL", "COMPLETE"]
    assert json.load(open(tmp_path / "summary.json"))["trials"][4]["state"] == "STOPPED"
    code, out, err = run_in_process(tune, [*argv, "--n-trials", "5"], capsys, with_stdout=True)
    assert code == 0 and "5 of 5 trials done; running 0" in out and len(optuna.load_study(study_name=name, storage=storage).trials) == 6


# ------------------------------------------------------------------ real tiny runs


@pytest.mark.slow
def test_a_tiny_local_study_writes_its_storage_and_a_rerun_adds_exactly_one_trial(tmp_path):
    optuna = pytest.importorskip("optuna")
    storage = f"sqlite:///{tmp_path / 'prm.db'}"
    flags = ["tune.py", "--method", "prm", "--seeds", "1", *TINY, "--storage", storage, "--runs-dir", str(tmp_path / "runs"),
             "--out", str(tmp_path / "summary.json")]
    first = run_script(*flags, "--n-trials", "2", "--workers", "2")
    assert first.returncode == 0, first.stderr[-2000:]
    assert (tmp_path / "prm.db").exists() and "best: trial" in first.stdout
    name = "prm__LunarLander-v3__512"
    before = optuna.load_study(study_name=name, storage=storage).trials
    assert [t.state.name for t in before] == ["COMPLETE", "COMPLETE"]
    for trial in before:  # each trial's value is read from its run's eval.csv, and the run is the suites' command
        folder = tmp_path / "runs" / name / f"trial{trial.number:04d}__seed1"
        assert trial.value == pytest.approx(tune.objective([str(folder)]))
        command = (folder / "command.txt").read_text()
        assert command.startswith("ppo_prm.py --score regret --seed 1 --total-timesteps 512 --threads 1 --env-id LunarLander-v3 --alpha ")
        assert "--teacher teachers/LunarLander-v3.pt" in command and command.strip().endswith("--num-steps 256 --eval-episodes 2")
    second = run_script(*flags, "--n-trials", "3", "--workers", "1")
    assert second.returncode == 0 and "2 of 3 trials done; running 1" in second.stdout, second.stderr[-2000:]
    after = optuna.load_study(study_name=name, storage=storage).trials
    assert len(after) == 3 and after[2].state.name == "COMPLETE" and after[2].params != before[0].params
    assert [(t.params, t.value, t.datetime_complete) for t in after[:2]] == [(t.params, t.value, t.datetime_complete) for t in before]
    assert [t["number"] for t in json.load(open(tmp_path / "summary.json"))["trials"]] == [0, 1, 2]


@pytest.mark.slow
def test_sigterm_stops_the_running_trial_and_its_run_within_seconds(tmp_path):
    optuna = pytest.importorskip("optuna")
    storage = f"sqlite:///{tmp_path / 's.db'}"
    proc = subprocess.Popen([sys.executable, "tune.py", "--method", "ppo", "--env-id", "CartPole-v1", "--seeds", "1", "--n-trials", "3",
                             "--total-timesteps", "10000000", "--workers", "1", "--storage", storage, "--runs-dir", str(tmp_path / "runs")],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 120
        while not glob.glob(str(tmp_path / "runs" / "*" / "trial0000__seed1" / "episodes.csv")) and time.time() < deadline:
            time.sleep(0.5)  # the run is training
        assert run_pids(tmp_path / "runs")
        start = time.time()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert time.time() - start < 15 and proc.returncode == 130 and err.strip().splitlines()[-1].startswith("error: stopped"), err
    assert not run_pids(tmp_path / "runs")
    study = optuna.load_study(study_name="ppo__CartPole-v1__10000000", storage=storage)
    assert [t.state.name for t in study.trials] == ["FAIL"] and study.user_attrs["stopped"] == [0] and not tune.counted(study)


@pytest.mark.slow
@pytest.mark.xdist_group("ray")  # one local Ray cluster at a time (pytest -n: the same test process)
def test_the_ray_tune_path_runs_trials_through_optuna_search_on_a_local_ray_cluster(tmp_path, ray_address):
    pytest.importorskip("ray.tune")
    optuna = pytest.importorskip("optuna")
    storage = f"sqlite:///{tmp_path / 'ray.db'}"
    # one trial after the other, two seeds each: the second is pruned after its first seed if it is below the first's there
    result = run_script("tune.py", "--method", "ppo", "--env-id", "CartPole-v1", "--seeds", "1", "2", "--n-trials", "2", *TINY,
                        "--workers", "1", "--pruner-startup-trials", "1", "--storage", storage, "--runs-dir", str(tmp_path / "runs"),
                        "--ray", ray_address)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "on Ray at" in result.stdout and "best: trial" in result.stdout
    first, second = optuna.load_study(study_name="ppo__CartPole-v1__512", storage=storage).trials
    assert first.state.name == "COMPLETE" and len(first.intermediate_values) == 2
    pruned = second.intermediate_values[1] < first.intermediate_values[1]
    assert second.state.name == ("PRUNED" if pruned else "COMPLETE") and len(second.intermediate_values) == (1 if pruned else 2)
    tune_dirs = glob.glob(str(tmp_path / "runs" / "ppo__CartPole-v1__512" / "ray" / "ray_trial_*"))
    assert len(tune_dirs) == 2
    for folder in tune_dirs:  # each seed's run folder came back as a checkpoint of its Tune trial; the values are read from them
        trial = next(t for t in (first, second) if t.params == json.load(open(os.path.join(folder, "params.json"))))
        checkpoints = sorted(glob.glob(os.path.join(folder, "checkpoint_*")))
        assert len(checkpoints) == len(trial.intermediate_values)
        for k in range(len(checkpoints)):
            assert trial.intermediate_values[k + 1] == pytest.approx(tune.objective(checkpoints[:k + 1]))
        if trial.state.name == "COMPLETE":
            assert trial.value == pytest.approx(tune.objective(checkpoints))
