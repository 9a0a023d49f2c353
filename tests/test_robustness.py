"""Runs that cannot lie: bad input refused in one line, non-finite numbers stop a run, run folders never overwritten,
files that fail to load or to save said so plainly."""

import glob
import os
import subprocess

import numpy as np
import pytest
import torch

import ppo_baseline
import ppo_prm
from common import cli
from common.cli import UserError
from common.evaluate import load_agent_actor, summarize_returns
from common.metrics import new_run_dir, read_episodes
from common.teacher import QNetwork, load_teacher, save_teacher
from tests.helpers import ROOT, run_in_process, run_script, short_run, tiny_teacher

TINY = ["--total-timesteps", "256", "--num-steps", "128", "--update-epochs", "1"]


def one_line_error(result) -> bool:
    return (result.returncode != 0 and result.stderr.startswith("error:") and result.stderr.strip().count("\n") == 0
            and "Traceback" not in result.stderr)


# ------------------------------------------------------------------ flags


@pytest.mark.parametrize("argv, message", [
    (["ppo_baseline.py", "--learning-rate", "nan"], "--learning-rate must be a finite number"),
    (["ppo_baseline.py", "--learning-rate", "inf"], "--learning-rate must be a finite number"),
    (["ppo_baseline.py", "--learning-rate", "-1"], "--learning-rate must be > 0"),
    (["ppo_baseline.py", "--gamma", "1.5"], "--gamma must be in [0, 1]"),
    (["ppo_baseline.py", "--max-grad-norm", "0"], "--max-grad-norm must be > 0"),
    (["ppo_baseline.py", "--ent-coef", "nan"], "--ent-coef must be a finite number"),
    (["ppo_baseline.py", "--num-steps", "0"], "--num-steps must be > 0"),
    (["ppo_baseline.py", "--hidden-size", "0"], "--hidden-size must be > 0"),
    (["ppo_baseline.py", "--num-steps", "abc"], "--num-steps"),
    (["ppo_baseline.py", "--no-such-flag", "1"], "Unrecognized options"),
    (["ppo_prm.py", "--alpha", "nan"], "--alpha must be a finite number"),
    (["ppo_prm.py", "--update-epochs", "0"], "--update-epochs must be > 0"),
    (["train_teacher.py", "--gamma", "nan"], "--gamma must be a finite number"),
    (["train_teacher.py", "--learning-rate", "-1"], "--learning-rate must be > 0"),
    (["train_teacher.py", "--learning-rate", "inf"], "--learning-rate must be a finite number"),
    (["train_teacher.py", "--eval-episodes", "0"], "--eval-episodes must be > 0"),
    (["train_teacher.py", "--hidden-sizes", "0", "64"], "--hidden-sizes must be positive"),
    (["common/evaluate.py", "agent.pt", "--episodes", "0"], "--episodes must be > 0"),
    (["reproduce.py", "--window", "0"], "--window must be > 0"),
    (["reproduce.py", "--workers", "0"], "--workers must be > 0"),
    (["reproduce.py", "--alpha", "nan"], "--alpha must be a finite number"),
    (["reproduce.py", "--seeds", "1", "1"], "--seeds must be distinct"),
    (["benchmarks/speed.py", "--repeats", "0"], "--repeats must be > 0"),
    (["benchmarks/profile_shares.py", "--profiles", "no_such_profile.txt"], "no_such_profile.txt does not exist"),
    (["benchmarks/profile_td3.py", "--gradient-steps", "0"], "--gradient-steps must be > 0"),
])
def test_every_bad_flag_is_refused_in_one_line_and_nothing_is_written(tmp_path, argv, message, capsys):
    import importlib
    import sys

    sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
    module = importlib.import_module(argv[0][: -len(".py")].replace("benchmarks/", "").replace("/", "."))
    out = ["--runs-dir", str(tmp_path / "runs")] if argv[0] in ("ppo_baseline.py", "ppo_prm.py", "train_teacher.py", "reproduce.py") else []
    code, stderr = run_in_process(module, [*argv[1:], *out], capsys)
    assert code != 0 and stderr.startswith("error:") and stderr.strip().count("\n") == 0, stderr
    assert message in stderr
    assert not (tmp_path / "runs").exists()


@pytest.mark.slow
def test_a_bad_flag_as_a_user_types_it(tmp_path):
    """The same refusal end to end, in a process of its own: one line, no traceback, nothing written."""
    for argv in (["train_teacher.py", "--gamma", "nan"], ["ppo_baseline.py", "--num-steps", "abc"]):
        result = run_script(*argv, "--runs-dir", str(tmp_path / "runs"))
        assert one_line_error(result), result.stderr
    assert not (tmp_path / "runs").exists()
    result = run_script("-m", "common.evaluate", "agent.pt", "--episodes", "abc")  # the evaluator's own main, too
    assert one_line_error(result) and "--episodes" in result.stderr, result.stderr


# ------------------------------------------------------------------ non-finite numbers stop a run


@pytest.mark.slow
def test_an_overflowing_alpha_stops_the_run_loudly_and_keeps_its_log(tmp_path):
    tiny_teacher(tmp_path / "teacher.pt")
    result = run_script("ppo_prm.py", "--alpha", "1e308", "--teacher", str(tmp_path / "teacher.pt"), "--save-model", *TINY,
                        "--runs-dir", str(tmp_path), "--run-name", "overflow")
    assert one_line_error(result) and result.returncode == 1, result.stderr
    assert "non-finite shaped reward at step 0" in result.stderr
    run_dir = tmp_path / "overflow"
    assert (run_dir / "episodes.csv").exists() and glob.glob(str(run_dir / "events.out.tfevents.*"))
    assert not (run_dir / "summary.json").exists() and not (run_dir / "agent.pt").exists()  # never looks finished


@pytest.mark.slow
def test_a_diverging_update_stops_the_run_before_it_saves_anything(tmp_path):
    result = run_script("ppo_baseline.py", "--learning-rate", "1e30", "--max-grad-norm", "1e30", "--save-model", *TINY,
                        "--runs-dir", str(tmp_path), "--run-name", "diverged")
    assert one_line_error(result) and result.returncode == 1, result.stderr
    assert "non-finite" in result.stderr
    assert not (tmp_path / "diverged" / "summary.json").exists() and not (tmp_path / "diverged" / "agent.pt").exists()


def test_check_finite_names_what_and_when():
    cli.check_finite("loss", np.array([1.0, 2.0]), 10)  # finite: passes
    for bad in (np.array([1.0, np.nan]), torch.tensor([np.inf]), float("-inf")):
        with pytest.raises(cli.RunError, match="non-finite loss at step 10"):
            cli.check_finite("loss", bad, 10)


def nan_teacher(path, value=float("nan")):
    q = QNetwork(8, 4, (16,))
    with torch.no_grad():
        q.net[0].weight[0, 0] = value
    save_teacher(str(path), q, dict(env_id="LunarLander-v3", obs_dim=8, n_actions=4, hidden_sizes=[16], total_timesteps=0, seed=0))


def write_raw_teacher(path, state_dict):
    """A teacher file written around save_checkpoint's own refusal of non-finite weights, as a foreign tool might."""
    meta = dict(env_id="LunarLander-v3", obs_dim=8, n_actions=4, hidden_sizes=[16], total_timesteps=0, seed=0)
    torch.save({"format": "stepscorer", "kind": "teacher", "meta": meta, "state_dict": state_dict}, path)


@pytest.mark.slow
@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_a_teacher_with_non_finite_weights_is_refused_everywhere(tmp_path, value):
    q = QNetwork(8, 4, (16,))
    state = {k: v.clone() for k, v in q.state_dict().items()}
    state["net.0.weight"][0, 0] = value
    write_raw_teacher(tmp_path / "bad.pt", state)
    with pytest.raises(UserError, match="holds NaN or infinite values"):
        load_teacher(str(tmp_path / "bad.pt"), "LunarLander-v3", 8, 4)
    if value != value:  # NaN: end to end as a user runs it too (inf takes the same path)
        for argv in (["ppo_prm.py", "--teacher", str(tmp_path / "bad.pt"), "--runs-dir", str(tmp_path / "runs")],
                     ["train_teacher.py", "--evaluate", str(tmp_path / "bad.pt")]):
            result = run_script(*argv)
            assert one_line_error(result) and "holds NaN or infinite values" in result.stderr, result.stderr
        assert not (tmp_path / "runs").exists()


def test_a_teacher_whose_q_values_overflow_is_refused(tmp_path):
    q = QNetwork(8, 4, (16,))
    state = {k: v.clone() for k, v in q.state_dict().items()}
    state["net.2.weight"].fill_(3e38)  # finite weights, infinite outputs
    write_raw_teacher(tmp_path / "huge.pt", state)
    with pytest.raises(UserError, match="outputs on a probe batch are NaN or infinite"):
        load_teacher(str(tmp_path / "huge.pt"))


def test_non_finite_weights_are_never_saved(tmp_path):
    with pytest.raises(UserError, match="refusing to save a teacher with non-finite weights"):
        nan_teacher(tmp_path / "nan.pt")
    assert not os.listdir(tmp_path)


# ------------------------------------------------------------------ run folders


@pytest.mark.slow
def test_reusing_a_run_name_is_refused_and_the_first_run_is_kept(tmp_path):
    first = run_script("ppo_baseline.py", *TINY, "--runs-dir", str(tmp_path), "--run-name", "mine")
    assert first.returncode == 0, first.stderr
    before = {p: open(p, "rb").read() for p in glob.glob(str(tmp_path / "mine" / "*"))}
    second = run_script("ppo_baseline.py", *TINY, "--seed", "3", "--runs-dir", str(tmp_path), "--run-name", "mine")
    assert one_line_error(second) and "already holds a run" in second.stderr, second.stderr
    assert {p: open(p, "rb").read() for p in glob.glob(str(tmp_path / "mine" / "*"))} == before


def test_a_taken_default_run_name_gets_a_suffix(tmp_path):
    first = new_run_dir(str(tmp_path), None, "Env__exp__1__1700000000")
    open(os.path.join(first, "episodes.csv"), "w").close()
    second = new_run_dir(str(tmp_path), None, "Env__exp__1__1700000000")
    assert second == first + "_2" and os.path.isdir(second)
    assert new_run_dir(str(tmp_path), "fresh", "unused").endswith("fresh")  # a named empty folder is fine


def unwritable_dir(tmp_path):
    """A folder this process cannot write, even as root (root ignores permission bits; /sys is read-only to it)."""
    if os.geteuid() == 0:
        return "/sys/stepscorer-cannot-write-here"
    folder = tmp_path / "read-only"
    folder.mkdir()
    folder.chmod(0o500)
    return str(folder / "runs")


@pytest.mark.slow
def test_runs_dir_that_is_a_file_or_unwritable_gives_one_line(tmp_path):
    (tmp_path / "a-file").write_text("not a folder")
    cases = (("ppo_baseline.py", str(tmp_path / "a-file"), "is a file, not a folder"),
             ("train_teacher.py", unwritable_dir(tmp_path), "cannot write the run folder"))
    for script, runs_dir, message in cases:
        result = run_script(script, "--total-timesteps", "256", "--runs-dir", runs_dir)
        assert one_line_error(result) and message in result.stderr, result.stderr


@pytest.fixture
def full_disk(tmp_path):
    """A real full file system: a tiny tmpfs, filled up. Needs root and mount; skipped elsewhere."""
    mount_point = tmp_path / "full"
    mount_point.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mount_point)], capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        fd = os.open(mount_point / "filler", os.O_WRONLY | os.O_CREAT)
        try:
            while True:
                os.write(fd, b"\0" * 4096)
        except OSError:  # ENOSPC: full
            pass
        os.close(fd)
        yield mount_point
    finally:
        subprocess.run(["umount", str(mount_point)], capture_output=True)


@pytest.mark.slow
def test_a_full_disk_gives_one_line_and_leaves_no_temporary_file(full_disk):
    q = QNetwork(8, 4, (64, 64))
    with pytest.raises(UserError, match="could not write"):
        save_teacher(str(full_disk / "t.pt"), q, dict(env_id="LunarLander-v3", obs_dim=8, n_actions=4, hidden_sizes=[64, 64],
                                                     total_timesteps=0, seed=0))
    assert sorted(os.listdir(full_disk)) == ["filler"]
    result = run_script("ppo_baseline.py", *TINY, "--runs-dir", str(full_disk / "runs"))
    assert one_line_error(result), result.stderr


@pytest.mark.slow
def test_physics_score_on_another_env_is_refused(tmp_path):
    result = run_script("ppo_prm.py", "--score", "physics", "--env-id", "CartPole-v1", "--runs-dir", str(tmp_path / "runs"))
    assert one_line_error(result) and "heuristic for LunarLander's 8 observations; CartPole-v1 has 4" in result.stderr
    assert not (tmp_path / "runs").exists()


# ------------------------------------------------------------------ checkpoint loaders, fuzzed


def fuzz_cases(tmp_path):
    """(name, path) of files that are not a valid checkpoint of the kind asked for, in as many ways as we can think of."""
    tiny_teacher(tmp_path / "good_teacher.pt")
    good = (tmp_path / "good_teacher.pt").read_bytes()
    rng = np.random.default_rng(0)
    cases = []

    def add(name, data=None, obj=None):
        path = tmp_path / f"{name}.pt"
        if data is not None:
            path.write_bytes(data)
        else:
            torch.save(obj, path)
        cases.append((name, str(path)))

    for cut in sorted(set(np.linspace(1, len(good) - 1, 25).astype(int)) | {1, 10, 100, len(good) // 2, len(good) - 1}):
        add(f"truncated_{cut}", good[:cut])
    for i in range(5):
        add(f"random_{i}", rng.bytes(int(rng.integers(1, 5000))))
    add("random_with_zip_magic", b"PK\x03\x04" + rng.bytes(2000))
    add("text", b"junk\n")
    add("empty", b"")
    import zipfile

    with zipfile.ZipFile(tmp_path / "other.zip", "w") as z:
        z.writestr("hello.txt", "not a checkpoint")
    add("foreign_zip", (tmp_path / "other.zip").read_bytes())
    base = torch.load(tmp_path / "good_teacher.pt", weights_only=True)
    meta, state = base["meta"], base["state_dict"]
    add("a_list", obj=[1, 2, 3])
    add("a_tensor", obj=torch.zeros(3))
    add("no_meta", obj={"format": "stepscorer", "kind": "teacher", "state_dict": state})
    add("meta_not_a_dict", obj={"format": "stepscorer", "kind": "teacher", "meta": "oops", "state_dict": state})
    add("state_not_a_dict", obj={"format": "stepscorer", "kind": "teacher", "meta": meta, "state_dict": [1]})
    add("state_of_non_tensors", obj={"format": "stepscorer", "kind": "teacher", "meta": meta, "state_dict": {"net.0.weight": 1.0}})
    for key in ("env_id", "obs_dim", "n_actions", "hidden_sizes", "total_timesteps", "seed"):
        add(f"missing_{key}", obj={**base, "meta": {k: v for k, v in meta.items() if k != key}})
    for key, value in (("obs_dim", "8"), ("obs_dim", 8.0), ("obs_dim", True), ("n_actions", -4), ("hidden_sizes", 16),
                       ("hidden_sizes", [0]), ("hidden_sizes", ["16"]), ("env_id", 3), ("obs_dim", 10**9)):
        add(f"meta_{key}_{value!r}"[:60], obj={**base, "meta": {**meta, key: value}})
    add("wrong_shapes", obj={**base, "meta": {**meta, "hidden_sizes": [32]}})
    add("missing_weight", obj={**base, "state_dict": {k: v for k, v in state.items() if k != "net.2.bias"}})
    add("nan_weight", obj={**base, "state_dict": {**state, "net.0.bias": torch.full_like(state["net.0.bias"], float("nan"))}})
    add("inf_weight", obj={**base, "state_dict": {**state, "net.2.weight": torch.full_like(state["net.2.weight"], float("inf"))}})
    add("agent_not_teacher", obj={**base, "kind": "agent"})
    add("other_format", obj={**base, "format": "sb3"})
    return cases


def test_fuzzed_checkpoints_are_refused_with_a_user_error_only(tmp_path):
    cases = fuzz_cases(tmp_path)
    assert len(cases) > 50
    for name, path in cases:
        for load in (lambda p: load_teacher(p, "LunarLander-v3", 8, 4), load_agent_actor):
            try:
                load(path)
            except UserError as e:
                assert "\n" not in str(e), name
            else:
                raise AssertionError(f"{name} was accepted")


@pytest.mark.slow
def test_a_text_file_as_teacher_or_agent_gives_one_line(tmp_path):
    (tmp_path / "j.pt").write_text("junk\n")
    for argv in (["ppo_prm.py", "--teacher", str(tmp_path / "j.pt")], ["train_teacher.py", "--evaluate", str(tmp_path / "j.pt")],
                 ["-m", "common.evaluate", str(tmp_path / "j.pt")]):
        result = run_script(*argv, "--runs-dir", str(tmp_path / "runs")) if argv[0] != "-m" else run_script(*argv)
        assert one_line_error(result) and "not a readable" in result.stderr, result.stderr


def test_agent_round_trip_still_loads(tmp_path):
    run_dir = ppo_baseline.main(short_run(ppo_baseline.Args, tmp_path, "saved", save_model=True, total_timesteps=512, num_steps=512))[0]
    actor, meta = load_agent_actor(os.path.join(run_dir, "agent.pt"))
    assert meta["obs_dim"] == 8 and actor(torch.zeros(1, 8)).shape == (1, 4)


# ------------------------------------------------------------------ stopping


def test_the_signal_handler_only_sets_a_flag(monkeypatch):
    """Raising from the handler could land in Box2D's destructor and be swallowed ('Exception ignored in ...')."""
    monkeypatch.setattr(cli, "_stop_requested", False)
    cli._request_stop(15, None)  # must not raise
    assert cli.stop_requested()
    with pytest.raises(KeyboardInterrupt):
        cli.raise_if_stopped()
    with pytest.raises(KeyboardInterrupt):  # a second signal: the user insists
        cli._request_stop(2, None)


# ------------------------------------------------------------------ wording of results


def test_summaries_use_the_sample_std_and_the_envs_own_threshold():
    returns = np.array([100.0, 200.0, 300.0, 500.0])
    lunar = summarize_returns(returns, "LunarLander-v3")
    assert lunar["std_return"] == pytest.approx(np.std(returns, ddof=1)) and lunar["solved_rate"] == 0.75
    assert summarize_returns(returns, "CartPole-v1")["solved_rate"] == 0.25  # CartPole's threshold is 475
    assert summarize_returns(returns, "Pendulum-v1")["solved_rate"] is None  # no threshold: no rate


def test_every_summary_records_the_cpu(tmp_path):
    import json

    run_dir = ppo_prm.main(short_run(ppo_prm.Args, tmp_path, "cpu", score="none", total_timesteps=512, num_steps=512))[0]
    summary = json.load(open(os.path.join(run_dir, "summary.json")))
    assert summary["cpu"] and summary["cpu"] != "unknown" and summary["code_version"]
    assert np.isfinite(read_episodes(run_dir)["return"]).all()
