"""reproduce.py end to end on a tiny grid, resume, its statistics, and the Ray path."""

import os
import shutil
import socket
import subprocess
import sys

import numpy as np
import pytest

import reproduce
from tests.helpers import run_script

TINY = ["--methods", "ppo", "prm", "--seeds", "1", "2", "--total-timesteps", "2048", "--workers", "2", "--bootstrap-resamples", "200"]


def test_tiny_grid_end_to_end_then_resume_reruns_only_the_removed_run(tmp_path):
    runs, out = tmp_path / "runs", tmp_path / "out"
    first = run_script("reproduce.py", *TINY, "--runs-dir", str(runs), "--out-dir", str(out))
    assert first.returncode == 0, first.stderr + first.stdout
    assert "0 of 4 runs already finished; running 4" in first.stdout
    report = (out / "report.md").read_text()
    assert "| PPO (baseline) |" in report and "| PPO + PRM (regret) |" in report and "(learning_curves.png)" in report
    assert (out / "learning_curves.png").stat().st_size > 1000
    rows = (out / "runs.csv").read_text().strip().splitlines()
    assert len(rows) == 5 and rows[0].startswith("method,seed,episodes,episodes_to_solve,solved,final_100_return")

    kept = (runs / "ppo__seed1" / "episodes.csv").stat().st_mtime_ns
    shutil.rmtree(runs / "prm__seed2")
    second = run_script("reproduce.py", *TINY, "--runs-dir", str(runs), "--out-dir", str(out))
    assert second.returncode == 0, second.stderr
    assert "3 of 4 runs already finished; running 1" in second.stdout
    assert (runs / "prm__seed2" / "summary.json").exists()
    assert (runs / "ppo__seed1" / "episodes.csv").stat().st_mtime_ns == kept  # a finished run is not rerun
    assert "other code versions" not in second.stderr

    summary = runs / "ppo__seed2" / "summary.json"
    summary.write_text(summary.read_text().replace('"code_version": "', '"code_version": "older-'))
    third = run_script("reproduce.py", *TINY, "--runs-dir", str(runs), "--out-dir", str(out))
    assert third.returncode == 0, third.stderr
    assert "1 finished run(s) (ppo__seed2) were made by other code versions" in third.stderr  # reused, but said


def test_a_failed_run_is_reported_and_does_not_stop_the_others(tmp_path, monkeypatch):
    broken = reproduce.Method("broken", ("ppo_baseline.py", "--num-steps", "-1"), False)
    monkeypatch.setitem(reproduce.METHODS, "broken", broken)
    args = reproduce.Args(methods=("broken", "ppo"), seeds=(1,), total_timesteps=2048, workers=2,
                          runs_dir=str(tmp_path / "runs"), out_dir=str(tmp_path / "out"), bootstrap_resamples=200)
    rows = reproduce.main(args)
    assert [r["method"] for r in rows] == ["ppo"]
    report = (tmp_path / "out" / "report.md").read_text()
    assert "**missing run** broken__seed1: failed, log" in report
    assert "must be positive" in (tmp_path / "runs" / "broken__seed1" / "log.txt").read_text()


def test_unknown_method_is_refused_in_one_line():
    result = run_script("reproduce.py", "--methods", "magic", "--report-only")
    assert result.returncode != 0 and result.stderr.strip() == (
        "error: unknown method 'magic'; choose from " + ", ".join(reproduce.METHODS))


def test_iqm_and_probability_of_improvement_match_their_definitions():
    iqm, (low, high) = reproduce.iqm_with_ci(np.array([1.0, 2.0, 3.0, 4.0, 100.0, -50.0, 2.5, 3.5]), 2000)
    assert iqm == pytest.approx(np.mean([2.0, 2.5, 3.0, 3.5]))  # the middle half of 8 runs
    assert low <= iqm <= high
    x, y = np.array([3.0, 4.0, 5.0]), np.array([1.0, 4.0, 2.0])
    poi, (low, high) = reproduce.probability_of_improvement(x, y, 2000)
    # pairs (x > y) + ties / 2: 3 beats 1, 2; 4 beats 1, 2, ties 4; 5 beats all three -> (2 + 2.5 + 3) / 9
    assert poi == pytest.approx(7.5 / 9)
    assert 0 <= low <= poi <= high <= 1


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_grid_on_a_local_ray_cluster_gathers_the_episode_files(tmp_path):
    pytest.importorskip("ray")
    ray_cli = os.path.join(os.path.dirname(sys.executable), "ray")
    port = free_port()
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    subprocess.run([ray_cli, "start", "--head", "--port", str(port), "--num-cpus", "2", "--include-dashboard=false",
                    "--disable-usage-stats"], check=True, capture_output=True, env=env, timeout=120)
    try:
        result = run_script("reproduce.py", "--methods", "ppo", "--seeds", "1", "2", "--total-timesteps", "2048",
                            "--bootstrap-resamples", "200", "--ray", f"127.0.0.1:{port}",
                            "--runs-dir", str(tmp_path / "runs"), "--out-dir", str(tmp_path / "out"))
    finally:
        subprocess.run([ray_cli, "stop", "--force"], capture_output=True, env=env, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    for seed in (1, 2):
        folder = tmp_path / "runs" / f"ppo__seed{seed}"
        assert (folder / "episodes.csv").read_text().startswith("episode,global_step,return,length")
        assert (folder / "summary.json").exists() and (folder / "command.txt").exists()
    assert "| PPO (baseline) |" in (tmp_path / "out" / "report.md").read_text()
