"""One file format for every saved network: a dict of metadata and a state_dict, loaded weights-only.

A checkpoint is {"format": "stepscorer", "kind": "teacher" | "agent", "meta": {...}, "state_dict": {...}}.
Only plain Python values and tensors go in, so `torch.load(..., weights_only=True)` reads it and a file
can never run code. Files are written to a temporary name and renamed, so a stopped save leaves the old
file or the new one, never half of one.
"""

import os
import pickle
import subprocess
import sys
import zipfile

import torch

from common.cli import UserError

FORMAT = "stepscorer"


def save_checkpoint(path: str, kind: str, meta: dict, state_dict: dict):
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = f"{path}.tmp{os.getpid()}"
    # clone: a parameter that is a view (see FlatAdam) would otherwise save its whole storage
    payload = {"format": FORMAT, "kind": kind, "meta": meta, "state_dict": {k: v.detach().clone() for k, v in state_dict.items()}}
    torch.save(payload, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: str, kind: str) -> dict:
    """The checkpoint at path, or UserError saying in one line why it is not a `kind`."""
    if not os.path.isfile(path):
        raise UserError(f"no {kind} file at {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, EOFError, zipfile.BadZipFile, pickle.UnpicklingError, ValueError, OSError) as e:
        first_line = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise UserError(f"{path} is not a readable {kind} file (truncated or not a checkpoint: {first_line[:120]})")
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise UserError(f"{path} is not a StepScorer checkpoint")
    if payload.get("kind") != kind:
        raise UserError(f"{path} holds a {payload.get('kind')}, not a {kind}")
    return payload


def load_weights(net: torch.nn.Module, payload: dict, path: str):
    """The checkpoint's weights into net, or UserError in one line if they do not fit it."""
    try:
        net.load_state_dict(payload["state_dict"])
    except (RuntimeError, KeyError) as e:
        raise UserError(f"{path}: weights do not fit its own metadata ({str(e).splitlines()[0][:120]})")


def check_env_match(meta: dict, path: str, kind: str, env_id: str, obs_dim: int, n_actions: int):
    """UserError when a checkpoint was made for another env or other spaces than the ones in use."""
    if meta["env_id"] != env_id:
        raise UserError(f"{path} is a {kind} for {meta['env_id']}, not for {env_id}")
    if (meta["obs_dim"], meta["n_actions"]) != (obs_dim, n_actions):
        raise UserError(
            f"{path} expects {meta['obs_dim']} observations and {meta['n_actions']} actions; "
            f"{env_id} has {obs_dim} and {n_actions}"
        )


def provenance() -> dict:
    """The command line and the code version (git commit, '+dirty' if code was modified) that made a file."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=5).stdout.strip()
        # dirty means changed code or teacher; outputs (results/) and docs do not change what a run does
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", "*.py", "pyproject.toml", "teachers"],
                               cwd=root, capture_output=True, text=True, timeout=5).stdout.strip()
        version = (commit or "unknown") + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        version = "unknown"
    return {"command": "python " + " ".join(sys.argv), "code_version": version}
