"""What a newcomer reads and waits for: no connection hangs, the last line names what README ranks, one name one quantity."""

import json
import os
import re
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from common.cli import UserError
from experiments.collect import student_alone_metrics
from tests.helpers import ROOT, run_script

TINY = ["--total-timesteps", "1024", "--num-steps", "256", "--update-epochs", "1", "--eval-interval", "256", "--eval-episodes", "2"]

# ------------------------------------------------------------------ no hang


def closed_port() -> int:
    """A loopback port nothing listens on (bound, then closed)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_ray_address_nothing_listens_at_is_refused_at_once():
    from experiments.ray_backend import probe

    port = closed_port()
    with pytest.raises(UserError, match=f"cannot reach the Ray cluster at 127.0.0.1:{port}: Connection refused"):
        probe(f"127.0.0.1:{port}")
    with pytest.raises(UserError, match="--ray must be HOST:PORT"):
        probe("127.0.0.1:port")


def test_w_and_b_online_with_no_server_is_refused_at_once(monkeypatch):
    from common.metrics import probe_wandb

    port = closed_port()
    monkeypatch.setenv("WANDB_MODE", "online")
    monkeypatch.setenv("WANDB_BASE_URL", f"http://127.0.0.1:{port}")
    with pytest.raises(UserError, match=f"--track cannot reach W&B at http://127.0.0.1:{port}: Connection refused"):
        probe_wandb()
    monkeypatch.setenv("WANDB_MODE", "offline")
    probe_wandb()  # offline needs no server


@pytest.mark.slow
@pytest.mark.parametrize("argv", [["tune.py", "--method", "ppo", "--n-trials", "1"], ["reproduce.py", "--methods", "ppo", "--seeds", "1"]])
def test_a_grid_on_an_unreachable_ray_cluster_ends_in_one_line(tmp_path, argv):
    if argv[0] == "tune.py":
        pytest.importorskip("optuna")
    pytest.importorskip("ray")
    # a hang guard, not a timing: the case retried for 590 s
    result = subprocess.run([sys.executable, *argv, "--ray", f"127.0.0.1:{closed_port()}", "--runs-dir", str(tmp_path / "runs")],
                            cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and result.stderr.startswith("error: cannot reach the Ray cluster"), result.stderr
    assert result.stderr.count("\n") == 1 and not (tmp_path / "runs").exists()


@pytest.mark.slow
def test_track_online_with_no_server_ends_in_one_line(tmp_path):
    pytest.importorskip("wandb")
    env = {**os.environ, "WANDB_MODE": "online", "WANDB_BASE_URL": f"http://127.0.0.1:{closed_port()}", "WANDB_API_KEY": "a" * 40}
    result = subprocess.run([sys.executable, "ppo_baseline.py", "--track", *TINY, "--runs-dir", str(tmp_path)], cwd=ROOT,
                            capture_output=True, text=True, timeout=120, env=env)
    assert result.returncode == 2 and result.stderr.startswith("error: --track cannot reach W&B"), result.stderr
    assert result.stderr.count("\n") == 1


# ------------------------------------------------------------------ what the user reads


@pytest.mark.slow
@pytest.mark.parametrize("script", ["ppo_baseline.py", "ppo_jsrl.py", "ppo_continuous.py"])  # every script prints it by one function
def test_the_last_line_is_the_student_alone_as_readme_ranks_it_beside_the_training_return(script, tmp_path):
    result = run_script(script, *TINY, "--runs-dir", str(tmp_path))
    assert result.returncode == 0, result.stderr
    last = result.stdout.strip().splitlines()[-1]
    match = re.fullmatch(r"done: final return, student alone (-?[\d.]+) \(deterministic, the mean of its last 3 evaluations; "
                         r"sampled (-?[\d.]+)\) \| training return \(last 100 episodes\) (-?[\d.]+|nan)", last)
    assert match, last
    folder = os.path.join(tmp_path, os.listdir(tmp_path)[0])
    summary = json.load(open(os.path.join(folder, "summary.json")))
    # one name, one quantity: summary.json's eval_final_return is runs.csv's (the mean of the last 3 evaluations' episodes)
    alone = student_alone_metrics(folder, summary["global_step"], 200.0)
    for suffix, printed in (("", match[1]), ("_sampled", match[2])):
        # eval.csv keeps each return to 4 decimals
        assert summary[f"eval_final_return{suffix}"] == pytest.approx(alone[f"eval_final_return{suffix}"], abs=1e-4)
        assert float(printed) == pytest.approx(summary[f"eval_final_return{suffix}"], abs=0.051)
    assert "final_eval_return" not in summary and summary["eval_last_return"] != summary["eval_final_return"]


def test_evaluate_prints_a_sentence_and_json_on_request(tmp_path, capsys):
    import ppo_baseline
    from common import evaluate
    from tests.helpers import run_in_process, short_run

    run_dir = ppo_baseline.main(short_run(ppo_baseline.Args, tmp_path, "x", save_model=True, eval_interval=0))[0]
    agent = os.path.join(run_dir, "agent.pt")
    code, out, _ = run_in_process(evaluate, [agent, "--episodes", "2"], capsys, with_stdout=True)
    assert code == 0 and re.fullmatch(rf"{re.escape(agent)} on LunarLander-v3, greedy: mean raw return -?[\d.]+ ± [\d.]+ \(sample "
                                      r"std\) over 2 episodes \(seeds 1000000..1000001\), solved \d+% \(return >= 200\)\n", out), out
    code, out, _ = run_in_process(evaluate, [agent, "--episodes", "2", "--json"], capsys, with_stdout=True)
    value = json.loads(out)
    assert code == 0 and value["episodes"] == 2 and value["env_id"] == "LunarLander-v3" and value["actions"] == "greedy"


def test_a_teachers_first_progress_line_shows_no_nan_or_infinity():
    from common.metrics import EpisodeLog, teacher_progress_line

    class NoEpisodes(EpisodeLog):
        def __init__(self):
            self.returns = self.own_returns = []

    line = teacher_progress_line(1, 1000, time.time() - 1, NoEpisodes(), {"mean_return": -np.inf, "global_step": 0})
    assert "nan" not in line and "inf" not in line and line.endswith("mean raw return (last 100)  none yet | best validation none yet")
    episodes = NoEpisodes()
    episodes.returns = episodes.own_returns = [-100.0, -50.0]
    line = teacher_progress_line(2, 1000, time.time() - 1, episodes, {"mean_return": 12.5, "global_step": 500})
    assert line.endswith("mean raw return (last 100)    -75.0 | best validation    12.5 at 500")

