"""Every file a command writes goes through here, so that "nothing is overwritten" holds by construction.

A command writes with write_file (text or bytes, atomically: a temporary file renamed over), create (a new file that must
not exist yet: a run's logs) or save_figure. Each write says whether it may replace an existing file: `replace` is True only
when the command was given --overwrite, or when the file is the same artefact its own command regenerates from its own
complete inputs (a suite's report from that suite's complete grid, a benchmark's table by the same benchmark command,
README's blocks from the committed values). Otherwise an existing file is refused in one line and nothing is written;
claim() makes that check for every output before a command starts its work. tests/test_outputs.py finds any write that
bypasses this module.
"""

import json
import os

from common.cli import UserError

REFUSED = "exists: give --overwrite to replace it (nothing was written)"


def claim(paths, replace: bool = False):
    """UserError in one line for the first of paths that exists (or is a folder) when it may not be replaced: called before a
    command does any work, so a refusal leaves everything as it was."""
    for path in paths:
        if os.path.isdir(path):
            raise UserError(f"{path} is a folder, not a file (nothing was written)")
        if os.path.exists(path) and not replace:
            raise UserError(f"{path} {REFUSED}")


def write_file(path: str, data, replace: bool = False):
    """data (str or bytes) as the file at path, made whole or not at all (a temporary file renamed over it); an existing
    file is replaced only if replace (see the module's docstring). Its folder is made if missing."""
    claim([path], replace)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    tmp = f"{path}.tmp{os.getpid()}"
    try:
        with open(tmp, "wb" if isinstance(data, bytes) else "w", newline="" if isinstance(data, str) else None) as f:
            f.write(data)
        if not replace and os.path.exists(path):  # made meanwhile by another process
            raise UserError(f"{path} {REFUSED}")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def write_json(path: str, value, replace: bool = False, **dump_options):
    """value as JSON (json.dumps with dump_options: indent, sort_keys) at path, as write_file."""
    write_file(path, json.dumps(value, **dump_options), replace)


def write_with(path: str, writer, replace: bool = False):
    """A file that a library writes itself (writer(tmp_path): torch.save, a figure's savefig), made whole or not at all."""
    claim([path], replace)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = f"{path}.tmp{os.getpid()}{os.path.splitext(path)[1]}"  # the suffix kept: savefig picks its format from it
    try:
        writer(tmp)
        if not replace and os.path.exists(path):
            raise UserError(f"{path} {REFUSED}")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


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
    """A command as an artefact records it: program and its flags, less --overwrite (which changes nothing of what is made)."""
    return " ".join([program, *(arg for arg in argv if arg != "--overwrite")])


def regenerates(json_path: str, command: str) -> bool:
    """Whether command remakes the artefact whose JSON is json_path: the "command" that JSON records is this one. A benchmark or
    a computed table replaces its own files only then (or with --overwrite); a shrunk or changed command writes elsewhere."""
    try:
        with open(json_path) as f:
            value = json.load(f)
    except (OSError, ValueError):
        return False
    return isinstance(value, dict) and str(value.get("command", "")).split() == command.split()
