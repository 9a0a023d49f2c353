"""Settings every test shares."""

import os
import socket
import subprocess
import sys

import pytest

os.environ["WANDB_MODE"] = "offline"  # --track in a test never reaches the network


def pytest_runtest_logreport(report):
    """With STEPSCORER_SKIPPED set to a file, each skipped test's id is appended to it: .ci/run runs README's test command with
    no extras installed, then installs them and reruns exactly the tests that skipped (pytest @file)."""
    path = os.environ.get("STEPSCORER_SKIPPED")
    if path and report.skipped and "PYTEST_XDIST_WORKER" not in os.environ:  # once, by pytest-xdist's controller
        with open(path, "a") as f:
            f.write(report.nodeid + "\n")


def pytest_collectreport(report):
    """A module skipped whole at collection (a module-level importorskip of an extra) is written too: its path reruns it."""
    pytest_runtest_logreport(report)


def pytest_collection_modifyitems(items):
    """The slow tests (whole runs) first, in their own order: with a test process a core (pytest-xdist), the quick ones then fill
    in beside the last slow one, instead of one core idling while the other runs it alone at the end."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)


@pytest.fixture(scope="session")
def ray_address():
    """The address of one local Ray cluster that the tests needing one share (they share the xdist_group "ray", so one test
    process): started at the first, stopped when the session ends (CI's time: a start and a stop cost seconds each)."""
    pytest.importorskip("ray")
    ray_cli = os.path.join(os.path.dirname(sys.executable), "ray")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    subprocess.run([ray_cli, "start", "--head", "--port", str(port), "--num-cpus", "2", "--include-dashboard=false",
                    "--disable-usage-stats"], check=True, capture_output=True, env=env, timeout=120)
    try:
        yield f"127.0.0.1:{port}"
    finally:
        subprocess.run([ray_cli, "stop", "--force"], capture_output=True, env=env, timeout=120)
