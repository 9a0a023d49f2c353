"""The grid as tasks on an existing Ray cluster; imported only with --ray."""

import os
import shutil
import subprocess
import sys

from common.cli import UserError, raise_if_stopped
from common.outputs import write_file
from experiments.launch import finish_run
from experiments.suites import ROOT

CONNECT_SECONDS = 30  # an address that does not answer is refused within this, never retried for minutes


def probe(address: str):
    """UserError in one line, before anything is run, if nothing listens at a --ray address (HOST:PORT, ray://HOST:PORT or auto)."""
    import socket

    if address == "auto":
        return
    host, _, port = address.removeprefix("ray://").rpartition(":")
    try:
        socket.create_connection((host or "127.0.0.1", int(port)), timeout=CONNECT_SECONDS / 3).close()
    except ValueError:
        raise UserError(f"--ray must be HOST:PORT (or auto), not {address!r}") from None
    except OSError as e:
        raise UserError(f"cannot reach the Ray cluster at {address}: {e.strerror or e} (nothing was run)") from None


def connect(address: str):
    """ray.init on the cluster at address, the repo shipped as the working dir; UserError in one line if nothing listens
    there, and a one-line error and exit 1 if it has not answered within CONNECT_SECONDS (ray.init retries for minutes)."""
    import threading

    import ray

    def give_up():  # ray.init cannot be interrupted: end the process, as a stop would, in one line
        os.write(2, f"error: the Ray cluster at {address} did not answer within {CONNECT_SECONDS} s (nothing was run)\n".encode())
        os._exit(1)

    watchdog = threading.Timer(CONNECT_SECONDS, give_up)
    watchdog.daemon = True
    watchdog.start()  # the probe and ray.init together within CONNECT_SECONDS
    try:
        probe(address)
        excludes = ["runs/", "results/", ".git/", ".venv/", "*.png"]
        ray.init(address=address, runtime_env={"working_dir": ROOT, "excludes": excludes}, log_to_driver=False)
    except (ConnectionError, RuntimeError, ValueError) as e:  # what ray.init raises for a cluster it cannot use
        first = (str(e).strip().splitlines() or [type(e).__name__])[0][:160]
        raise UserError(f"cannot use the Ray cluster at {address}: {first}") from None
    finally:
        watchdog.cancel()


def remote_run(command: list, run_name: str, run_names: list) -> tuple:
    """Executed as a Ray task: run one job's command in a scratch folder, return (code, {run name: {file: bytes}})."""
    import tempfile

    with tempfile.TemporaryDirectory() as scratch:
        proc = subprocess.run([sys.executable, *command, "--runs-dir", scratch, "--run-name", run_name],
                              capture_output=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
        outputs = {}
        for name in run_names:
            files = outputs[name] = {"log.txt": proc.stdout + proc.stderr}
            folder = os.path.join(scratch, name)
            for dirpath, _, filenames in os.walk(folder):
                for filename in filenames:
                    path = os.path.join(dirpath, filename)
                    with open(path, "rb") as f:
                        files[os.path.relpath(path, folder)] = f.read()
        return proc.returncode, outputs


def run_on_ray(jobs: list, args, on_done):
    """Submit every job as a Ray task (the repo is shipped as the working dir; a job of several seeds is one task) and write
    back its runs' files."""
    try:
        import ray
    except ImportError:
        raise UserError("--ray needs ray: pip install -e .[ray]") from None
    connect(args.ray)
    task = ray.remote(num_cpus=1)(remote_run)
    pending = {task.remote(job.command(), job.run_name(), [run.name for run in job.runs]): job for job in jobs}
    try:
        while pending:
            raise_if_stopped()
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=5.0)
            for ref in ready:
                job = pending.pop(ref)
                code, outputs = ray.get(ref)
                for run in job.runs:
                    folder = run.folder(args.runs_dir)
                    shutil.rmtree(folder, ignore_errors=True)
                    for rel, data in outputs[run.name].items():
                        write_file(os.path.join(folder, rel), data)
                    on_done(run, finish_run(run, code, args.runs_dir), os.path.join(folder, "log.txt"))
            on_done(None, None, None)
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
        ray.shutdown()
