"""Settings every test shares."""

import os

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
