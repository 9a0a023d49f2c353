"""The paper's metrics on hand-made episode files with known answers."""

import numpy as np
import pytest

from common.metrics import EpisodeLog, read_episodes
from experiments.collect import episodes_to_solve, final_average, moving_average, stability


def write_returns(tmp_path, returns):
    log = EpisodeLog(str(tmp_path))
    for i, r in enumerate(returns):
        log.add(100 * (i + 1), r, 100)
    log.close()
    return read_episodes(str(tmp_path))["return"]


def test_solved_at_a_known_episode(tmp_path):
    # 150 episodes at 0, then 300 from episode 151 on: the 100-episode mean reaches 200 once 67 of the
    # last 100 are 300 (67 * 3 = 201 >= 200; 66 * 3 = 198 < 200), i.e. at episode 150 + 67 = 217.
    returns = write_returns(tmp_path, [0.0] * 150 + [300.0] * 100)
    assert episodes_to_solve(returns, 200, 100) == (217, True)


def test_never_solved_is_censored_at_its_episode_count(tmp_path):
    returns = write_returns(tmp_path, [199.0] * 300)
    assert episodes_to_solve(returns, 200, 100) == (300, False)


def test_fewer_episodes_than_the_window(tmp_path):
    returns = write_returns(tmp_path, [250.0] * 40)
    assert episodes_to_solve(returns, 200, 100) == (40, False)  # no full window: not solved, censored at 40
    assert final_average(returns, 100) == 250.0
    assert np.isnan(stability(returns, 100))
    assert len(moving_average(returns, 100)) == 0


def test_final_average_is_the_mean_of_the_last_100():
    returns = np.concatenate([np.full(50, -100.0), np.arange(100.0)])
    assert final_average(returns, 100) == pytest.approx(49.5)


def test_stability_is_zero_for_a_flat_second_half_and_grows_with_swings():
    flat = np.concatenate([np.linspace(-200, 100, 300), np.full(700, 100.0)])
    assert stability(flat, 100) == pytest.approx(0.0, abs=1e-9)
    swinging = np.concatenate([np.linspace(-200, 100, 300), np.tile([0.0] * 100 + [200.0] * 100, 4)])
    assert stability(swinging, 100) > 30


def test_episode_file_round_trip_keeps_extra_columns(tmp_path):
    log = EpisodeLog(str(tmp_path), extra_columns=["shaped_return"])
    log.add(10, 1.5, 10, -3.25)
    log.close()
    episodes = read_episodes(str(tmp_path))
    assert episodes["return"].tolist() == [1.5] and episodes["shaped_return"].tolist() == [-3.25]


def test_a_summary_records_its_processs_cpu_seconds(tmp_path):
    import json
    import time

    from common.metrics import write_summary

    before = time.process_time()
    write_summary(str(tmp_path), {"seed": 1})
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["seed"] == 1 and round(before, 1) <= summary["cpu_seconds"] <= round(time.process_time(), 1) + 0.1
