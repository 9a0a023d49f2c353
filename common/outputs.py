"""Every file a command writes goes through here, so that "nothing is overwritten" holds by construction.

A command writes with write_file (text or bytes), write_json or write_with (a file a library writes: torch.save, savefig),
each whole or not at all (a temporary file renamed over), or create (a new file that must not exist yet: a run's logs).
Each write says whether it may replace an existing file: `replace` is True only when the command was given --overwrite, or
when the file is the same artefact its own command regenerates from its own complete inputs (a suite's report from that
suite's complete grid, a benchmark's table by the same benchmark command, README's blocks from the committed values).
Otherwise an existing file is refused in one line and nothing is written; claim() makes that check for every output before
a command starts its work. The libraries that log a run (TensorBoard, W&B) write into the new run folder that
common.metrics.new_run_dir made. tests/test_outputs.py finds any write that bypasses this module.
"""

import json
import os
import shlex

from common.cli import UserError

OVERWRITE_HINT = "give --overwrite to replace it"


def claim(paths, replace: bool = False, hint: str = OVERWRITE_HINT):
    """UserError in one line, before a command does any work (so a refusal leaves everything as it was), for the first of
    paths that exists when it may not be replaced, that is a folder, or that two of the outputs share."""
    paths = list(paths)
    for k, path in enumerate(paths):
        if os.path.isdir(path):
            raise UserError(f"{path} is a folder, not a file (nothing was written)")
        if any(os.path.abspath(path) == os.path.abspath(other) for other in paths[:k]):
            raise UserError(f"{path} is named for two of the outputs: give them different paths (nothing was written)")
        if os.path.exists(path) and not replace:
            raise UserError(f"{path} exists: {hint} (nothing was written)")


def write_with(path: str, writer, replace: bool = False, hint: str = OVERWRITE_HINT):
    """The file at path as writer(temporary path) makes it, whole or not at all (renamed over path); an existing file is
    replaced only if replace (see the module's docstring). Its folder is made if missing."""
    claim([path], replace, hint)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = f"{path}.tmp{os.getpid()}{os.path.splitext(path)[1]}"  # the suffix kept: savefig picks its format from it
    try:
        writer(tmp)
        if not replace and os.path.exists(path):  # made meanwhile by another process
            raise UserError(f"{path} exists: {hint} (nothing was written)")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def write_file(path: str, data, replace: bool = False, hint: str = OVERWRITE_HINT):
    """data (str or bytes) as the file at path, as write_with."""

    def write(tmp):
        with open(tmp, "wb" if isinstance(data, bytes) else "w", newline=None if isinstance(data, bytes) else "") as f:
            f.write(data)

    write_with(path, write, replace, hint)


def write_json(path: str, value, replace: bool = False, **dump_options):
    """value as JSON (json.dumps with dump_options: indent, sort_keys) at path, as write_file."""
    write_file(path, json.dumps(value, **dump_options), replace)


def create(path: str, newline: str | None = None):
    """A new file opened for writing (a run's log, its episodes.csv): never an existing one (FileExistsError)."""
    return open(path, "x", newline=newline)


def open_lock(path: str):
    """A lock file (its content the owner's pid, not an artefact), opened for reading and writing, made if missing."""
    return open(path, "a+")


def writable_dir(folder: str, what: str) -> str:
    """folder, made if missing, after a test write; UserError in one line if it cannot be written."""
    if os.path.exists(folder) and not os.path.isdir(folder):
        raise UserError(f"{what} {folder} is a file, not a folder")
    try:
        os.makedirs(folder, exist_ok=True)
        probe = os.path.join(folder, f".write-test{os.getpid()}")
        with create(probe) as f:
            f.write("ok")
        os.remove(probe)
    except OSError as e:
        raise UserError(f"cannot write {what} {folder}: {e.strerror}") from None
    return folder


def command_line(program: str, argv: list) -> str:
    """A command as an artefact records it: program and its flags, less --overwrite (which changes nothing of what is made),
    each flag quoted where a shell needs it (a value with spaces), so the line can be pasted to rerun it."""
    return " ".join([program, *(shlex.quote(arg) for arg in argv if arg != "--overwrite")])


def regenerates(json_path: str, command: str) -> bool:
    """Whether command remakes the artefact whose JSON is json_path: the "command" that JSON records is this one. A benchmark or
    a computed table replaces its own files only then (or with --overwrite); a shrunk or changed command writes elsewhere."""
    try:
        with open(json_path) as f:
            value = json.load(f)
    except (OSError, ValueError):
        return False
    return isinstance(value, dict) and str(value.get("command", "")).split() == command.split()
