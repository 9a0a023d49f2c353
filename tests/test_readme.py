"""Every command README shows works as written: each is run with flags appended that shrink it to seconds and send
its outputs to a scratch folder (later flags win, so README's own values are overridden, not removed)."""

import importlib.util
import os
import re
import shlex

import pytest

from tests.helpers import ROOT, TINY_SUITES, run_script

TINY_PPO = ["--total-timesteps", "256", "--num-steps", "128", "--update-epochs", "1"]


def readme_commands() -> list:
    """Every `python ...` command in README and results/README.md: lines of their code blocks and inline code, split at && and
    # comments."""
    text = "\n".join(open(os.path.join(ROOT, name)).read() for name in ("README.md", os.path.join("results", "README.md")))
    pieces = []
    for block in re.findall(r"```(?:bash|sh)?\n(.*?)```", text, re.S):
        pieces += block.splitlines()
    pieces += re.findall(r"`([^`\n]+)`", re.sub(r"```.*?```", "", text, flags=re.S))
    commands = []
    for piece in pieces:
        for part in piece.split("#")[0].split("&&"):
            part = part.strip()
            if part.startswith("python "):
                commands.append(part)
    return sorted(set(commands))


def shrunk(command: str, scratch: str):
    """(argv for run_script, why it is skipped or None): README's command plus flags that make it small."""
    argv = shlex.split(command)[1:]
    script = " ".join(argv[:2]) if argv[0] == "-m" else argv[0]
    runs, out = os.path.join(scratch, "runs"), os.path.join(scratch, "out")
    if script == "-m pytest":
        return None, "the test command itself"
    if "--ray" in argv:
        return None, "needs a Ray cluster (tests/test_reproduce.py starts one)"
    sb3_suite = script == "reproduce.py" and "tuning" in argv  # the tuning suite runs SB3's PPO beside ours
    if ("sb3" in command or "speed.py" in script or sb3_suite) and importlib.util.find_spec("stable_baselines3") is None:
        return None, "needs the bench extra (stable-baselines3)"
    if "yours" in command:
        return None, "the fork recipe's own file, which you write"
    if "--import-sb3" in argv:
        return None, "needs an SB3 model: tests/test_sb3_import.py makes tiny ones and imports them"
    if script == "-m experiments.readme":
        return None, "it rewrites README: tests/test_reproduce.py checks README's blocks against the committed values"
    if "--track" in argv and importlib.util.find_spec("wandb") is None:
        return None, "needs the track extra (wandb)"
    if script == "tune.py" and importlib.util.find_spec("optuna") is None:
        return None, "needs the tune extra (optuna, ray[tune])"
    bare = without_size_and_output(argv)
    if bare != argv and bare in [shlex.split(c)[1:] for c in readme_commands()]:
        return None, f"`python {shlex.join(bare)}`, which README shows too, runs it small (CI's time)"
    if script == "benchmarks/precision.py":
        return None, "tests/test_td3.py runs it tiny and checks its table (CI's time)"
    covered = {**dict.fromkeys(TINY_SUITES, "tests/test_reproduce.py"), **dict.fromkeys(("minigrid", "mujoco"), "tests/test_breadth.py")}
    if script == "reproduce.py" and argv[1:2] == ["--suite"] and len(argv) == 3 and argv[2] in covered:
        return None, f"{covered[argv[2]]} runs the {argv[2]} suite tiny and checks its report (CI's time)"
    if script.startswith("ppo_") and script.endswith(".py"):  # every PPO method file takes the same flags
        extra = [*TINY_PPO, "--runs-dir", runs]
    elif script == "train_teacher.py":
        extra = ["--total-timesteps", "1500", "--learning-starts", "500", "--eval-interval", "1000", "--eval-episodes", "1",
                 "--test-episodes", "2", "--runs-dir", runs, "--save-path", os.path.join(scratch, "teacher.pt")]
    elif script == "train_teacher_td3.py":
        extra = ["--total-timesteps", "300", "--learning-starts", "100", "--eval-interval", "200", "--eval-episodes", "1",
                 "--test-episodes", "1", "--hidden-sizes", "16", "16", "--runs-dir", runs,
                 "--save-path", os.path.join(scratch, "teacher.pt")]
    elif script == "reproduce.py":
        extra = ["--seeds", "1", "--confirmation-seeds", "2", "--total-timesteps", "256", "--matched-budget-steps", "512",
                 "--bootstrap-resamples", "100", "--runs-dir", runs, "--out-dir", out]
        if "--methods" not in argv and "--report-only" not in argv:  # CI's time: PPO, PRM and a guide that acts (its † rows, a
            extra += ["--methods", "ppo", "prm", "jsrl"]  # tuned integer) end to end; every cell's flags are checked in test_reproduce.py
    elif script == "benchmarks/speed.py":
        extra = ["--total-timesteps", "1000", "--repeats", "1", "--out", os.path.join(scratch, "speed.md")]
        extra += ["--pack-sizes", "1", "2"] if "seeds" in argv else []
        extra += ["--teacher-steps", "50", "--floor-steps", "200", "--tasks", "Hopper-v5"] if "envs" in argv else []
    elif script == "tune.py":
        extra = ["--n-trials", "1", "--total-timesteps", "512", "--seeds", "1", "--storage", f"sqlite:///{scratch}/tune.db",
                 "--runs-dir", runs, "--out", os.path.join(scratch, "tune.json")]
    elif script == "benchmarks/pack_vs_solo.py":  # from committed files; its outputs into scratch, not results/
        extra = [scratch]
    elif script == "-m experiments.launch":  # named in prose: its help
        extra = ["--help"]
    elif script == "-m experiments.families":
        extra = ["--out", os.path.join(scratch, "families.md"), "--bootstrap-resamples", "200"]
    elif script == "-m experiments.cost":
        extra = ["--out", os.path.join(scratch, "cost.json")]
    elif script == "-m experiments.residual":
        extra = ["--episodes", "1", "--out", os.path.join(scratch, "residual.json")]
    elif script == "-m common.evaluate":
        argv = [scratch_agent(scratch) if "<" in a else a for a in argv]
        extra = ["--episodes", "1"]
    else:
        raise AssertionError(f"README shows `{command}`: teach tests/test_readme.py how to run {script} small")
    return argv + extra, None


def without_size_and_output(argv: list) -> list:
    """argv less the flags that only set a run's size and where its table goes, which the shrinking replaces anyway."""
    kept, skip = [], False
    for arg in argv:
        if skip or arg in ("--total-timesteps", "--out"):
            skip = not skip
            continue
        kept.append(arg)
    return kept


def scratch_agent(scratch: str) -> str:
    path = os.path.join(scratch, "agent-run", "agent.pt")
    if not os.path.exists(path):
        result = run_script("ppo_baseline.py", *TINY_PPO, "--save-model", "--runs-dir", scratch, "--run-name", "agent-run")
        assert result.returncode == 0, result.stderr
    return path


def test_readme_shows_the_install_main_job_and_test_commands_first():
    text = open(os.path.join(ROOT, "README.md")).read()
    first_block = re.search(r"```(?:bash|sh)?\n(.*?)```", text, re.S).group(1)
    assert "pip install" in first_block and "python ppo_prm.py --alpha 1.0 --seed 42" in first_block and "python -m pytest" in first_block


@pytest.mark.slow
@pytest.mark.parametrize("command", readme_commands())
def test_every_readme_command_runs_as_written(command, tmp_path):
    """Each command its own test and its own process: one that times out on a loaded machine fails alone."""
    argv, skip = shrunk(command, str(tmp_path))
    if skip:
        pytest.skip(skip)
    before = committed_outputs()
    result = run_script(*argv)
    assert result.returncode == 0, f"`{command}` failed:\n{result.stderr[-2000:]}"
    assert committed_outputs() == before, f"`{command}`, shrunk, wrote into the repo's results/ or teachers/"


def committed_outputs() -> dict:
    """Every file under results/ and teachers/ with its size and modification time: what a README command must not touch."""
    found = {}
    for top in ("results", "teachers"):
        for folder, _, files in os.walk(os.path.join(ROOT, top)):
            for name in files:
                stat = os.stat(os.path.join(folder, name))
                found[os.path.join(folder, name)] = (stat.st_size, stat.st_mtime_ns)
    return found
