"""One file format for every saved network: a dict of metadata and a state_dict, loaded weights-only.

A checkpoint is {"format": "stepscorer", "kind": "teacher" | "agent", "meta": {...}, "state_dict": {...}}.
Only plain Python values and tensors go in, so `torch.load(..., weights_only=True)` reads it and a file
can never run code. Files are written to a temporary name and renamed, so a stopped save leaves the old
file or the new one, never half of one. A loaded file is checked before it is trusted: its metadata's
types, its sizes, and every weight finite.
"""

import os
import platform
import subprocess
import sys

import torch

from common.cli import UserError
from common.outputs import write_with

FORMAT = "stepscorer"
# What a network file must say of itself, and the type of each: a loader builds the network from these.
NETWORK_META = {"env_id": str, "obs_dim": int, "n_actions": int, "hidden_sizes": list}
MAX_PARAMETERS = 50_000_000  # far above any network here: a corrupt size must not allocate gigabytes


def with_article(noun) -> str:
    """noun with its indefinite article: "a teacher", "an agent"."""
    noun = str(noun)
    return f"{'an' if noun[:1].lower() in 'aeiou' else 'a'} {noun}"


def save_checkpoint(path: str, kind: str, meta: dict, state_dict: dict, replace: bool = False):
    """Write atomically (common.outputs: an existing file only if replace); UserError (and no temporary file left) if the disk
    refuses, or a weight is not finite."""
    bad = [k for k, v in state_dict.items() if not torch.isfinite(v).all()]
    if bad:
        raise UserError(f"refusing to save {with_article(kind)} with non-finite weights ({bad[0]}) to {path}")
    # clone: a parameter that is a view (see FlatAdam) would otherwise save its whole storage
    payload = {"format": FORMAT, "kind": kind, "meta": meta, "state_dict": {k: v.detach().clone() for k, v in state_dict.items()}}
    try:
        write_with(path, lambda tmp: torch.save(payload, tmp), replace)
    except (OSError, RuntimeError) as e:  # a full disk shows as torch's RuntimeError from its zip writer
        reason = getattr(e, "strerror", None) or str(e).strip().splitlines()[0][:120]
        raise UserError(f"could not write {path}: {reason}") from None


def load_checkpoint(path: str, kind: str) -> dict:
    """The checkpoint at path, or UserError saying in one line why it is not a `kind`."""
    if not os.path.isfile(path):
        raise UserError(f"no {kind} file at {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001  any unreadable file, whatever the unpickler or zip reader raises
        first_line = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise UserError(f"{path} is not a readable {kind} file (truncated or not a checkpoint: {first_line[:120]})") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise UserError(f"{path} is not a StepScorer checkpoint")
    if payload.get("kind") != kind:
        raise UserError(f"{path} holds {with_article(payload.get('kind'))}, not {with_article(kind)}")
    if not isinstance(payload.get("meta"), dict) or not isinstance(payload.get("state_dict"), dict):
        raise UserError(f"{path} is {with_article(kind)} file without its metadata or weights")
    if not all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in payload["state_dict"].items()):
        raise UserError(f"{path}: its weights are not a dict of named tensors")
    return payload


def check_network_meta(meta: dict, path: str, required: dict = NETWORK_META):
    """UserError unless meta has every required key with the right type and sane sizes."""
    for key, kind in required.items():
        if key not in meta:
            raise UserError(f"{path}: its metadata lacks {key}")
        value = meta[key]
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            raise UserError(f"{path}: metadata {key} is {type(value).__name__}, not {kind.__name__}")
    sizes = [meta["obs_dim"], *meta["hidden_sizes"], meta["n_actions"]]
    if not all(isinstance(s, int) and not isinstance(s, bool) and s > 0 for s in sizes):
        raise UserError(f"{path}: metadata sizes must be positive whole numbers, not {sizes}")
    if sum(a * b + b for a, b in zip(sizes[:-1], sizes[1:])) > MAX_PARAMETERS:
        raise UserError(f"{path}: metadata sizes {sizes} describe a network far too large to be one of ours")


def load_weights(net: torch.nn.Module, payload: dict, path: str, probe_dim: int | None = None):
    """The checkpoint's weights into net, or UserError in one line if they do not fit it or are not finite.

    With probe_dim, the net's outputs on a fixed probe batch must be finite too (huge weights overflow).
    """
    try:
        net.load_state_dict(payload["state_dict"])
    except (RuntimeError, KeyError) as e:
        raise UserError(f"{path}: weights do not fit its own metadata ({str(e).splitlines()[0][:120]})") from None
    bad = [name for name, tensor in net.state_dict().items() if not torch.isfinite(tensor).all()]
    if bad:
        raise UserError(f"{path}: weight {bad[0]} holds NaN or infinite values")
    if probe_dim is not None:
        probe = torch.randn(256, probe_dim, generator=torch.Generator().manual_seed(0)) * 10  # its own RNG: the caller's stays
        with torch.no_grad():
            if not torch.isfinite(net(probe)).all():
                raise UserError(f"{path}: its outputs on a probe batch are NaN or infinite")


def check_env_match(meta: dict, path: str, kind: str, env_id: str, obs_dim: int, n_actions: int):
    """UserError when a checkpoint was made for another env or other spaces than the ones in use."""
    if meta["env_id"] != env_id:
        raise UserError(f"{path} is {with_article(kind)} for {meta['env_id']}, not for {env_id}")
    if (meta["obs_dim"], meta["n_actions"]) != (obs_dim, n_actions):
        raise UserError(
            f"{path} expects {meta['obs_dim']} observations and {meta['n_actions']} actions; "
            f"{env_id} has {obs_dim} and {n_actions}"
        )


def cpu_model() -> str:
    """The CPU's model name and the vector extensions that pick torch's and numpy's float kernels: runs are
    bitwise reproducible on one such CPU, not across them (a VM may show only a generic model name)."""
    model, flags = platform.processor() or platform.machine() or "unknown", set()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                elif line.startswith("flags"):
                    flags = set(line.split(":", 1)[1].split())
                    break
    except OSError:
        pass
    extensions = [x for x in ("avx", "avx2", "fma", "avx512f", "avx512_bf16", "avx512_vnni", "amx_tile") if x in flags]
    return f"{model} [{' '.join(extensions)}]" if extensions else model


def provenance() -> dict:
    """The command line, the code version (git commit, '+dirty' if code was modified) and the CPU that made a file."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=5).stdout.strip()
        # dirty means changed code or teacher; outputs (results/), docs, tests and the experiment layer (it plans and reports
        # runs, it is not in them) do not change what a run does
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", "*.py", "pyproject.toml", "teachers",
                                ":(exclude)experiments", ":(exclude)tests", ":(exclude)reproduce.py", ":(exclude)tune.py"],
                               cwd=root, capture_output=True, text=True, timeout=5).stdout.strip()
        version = (commit or "unknown") + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        version = "unknown"
    return {"command": "python " + " ".join(sys.argv), "code_version": version, "cpu": cpu_model()}
