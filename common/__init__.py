"""Plumbing shared by the StepScorer scripts: env factory, networks, checkpoints, evaluation, metrics, seeds in one process.

The algorithms themselves live in the top-level scripts (ppo_baseline.py, ppo_prm.py, train_teacher.py, ...), but for JSRL's
curriculum, which its two learners share (jump_start.py). A script imports
this package first, so that a Ctrl-C during its slow imports (torch takes seconds) ends in one line, not a traceback;
run_command then takes over stopping (common/cli.py).
"""

import os
import signal


def _stopped_while_importing(signum, frame):
    os.write(2, b"error: stopped\n")  # to the fd: sys.stderr may be redirected just now (parse_args captures tyro's)
    os._exit(130)  # nothing is open yet: no file to flush


if signal.getsignal(signal.SIGINT) is signal.default_int_handler:  # leave an inherited "ignore" as it is
    signal.signal(signal.SIGINT, _stopped_while_importing)

import common.env  # noqa: E402, F401  registers the flat MiniGrid tasks (MiniGridFlat-*) for every gym.make of the scripts
