"""Where a report's runs are read from: the runs folder, or the compressed archive committed beside the report.

A report commits the data behind every number it prints: each run's episodes.csv, eval.csv, updates.csv, summary.json
and command.txt, in results/<suite>/runs.tar.xz. The archive is written reproducibly (sorted members, no times, no
owners, xz preset 9), so rewriting it from the same runs gives the same bytes, and --report-only on a clone with no
runs/ reads it instead of a runs folder. A grid a session left unfinished commits the archive of its finished runs, and a
later session's grid, on a fresh clone, restores them from it (restore_runs) instead of running them again.
"""

import io
import lzma
import os
import tarfile
import tempfile

from common.outputs import write_file

ARCHIVE = "runs.tar.xz"
KEPT = ("episodes.csv", "eval.csv", "updates.csv", "summary.json", "command.txt")


def write_archive(path: str, runs_dir: str, names: list, replace: bool = False):
    """The kept files of the named runs (folders under runs_dir) as one archive at path, written atomically."""
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w", format=tarfile.USTAR_FORMAT) as tar:
        for name in sorted(names):
            for kept in KEPT:
                source = os.path.join(runs_dir, name, kept)
                if not os.path.exists(source):
                    continue
                with open(source, "rb") as f:
                    data = f.read()
                info = tarfile.TarInfo(f"{name}/{kept}")
                info.size, info.mtime, info.mode, info.uid, info.gid, info.uname, info.gname = len(data), 0, 0o644, 0, 0, "", ""
                tar.addfile(info, io.BytesIO(data))
    write_file(path, lzma.compress(buffer.getvalue(), preset=9), replace)


def archive_names(path: str) -> set:
    """The run folders an archive holds."""
    with tarfile.open(path, "r:xz") as tar:
        return {member.name.split("/")[0] for member in tar.getmembers()}


def archive_commands(path: str) -> dict:
    """{run folder: the command that made it} of the finished runs an archive holds (their command.txt)."""
    with tarfile.open(path, "r:xz") as tar:
        return {m.name[: -len("/command.txt")]: tar.extractfile(m).read().decode().strip() for m in tar.getmembers()
                if m.isfile() and m.name.endswith("/command.txt")}


def extract_archive(path: str) -> str:
    """The archive's runs in a new temporary folder (removed when the process ends), as a runs folder to read."""
    folder = tempfile.mkdtemp(prefix="stepscorer-runs-")
    import atexit
    import shutil

    atexit.register(shutil.rmtree, folder, True)
    with tarfile.open(path, "r:xz") as tar:
        tar.extractall(folder, filter="data")  # plain files only: a member can write nowhere else
    return folder


def holds_run(folder: str, command: str) -> bool:
    """Whether folder holds a finished run of command (the command.txt a launcher writes once a run succeeded)."""
    try:
        with open(os.path.join(folder, "command.txt")) as f:
            return f.read().strip() == command
    except OSError:
        return False


def restore_runs(path: str, runs_dir: str, commands: dict, over_unfinished: bool = False) -> list:
    """The runs the archive at path holds, made by the command commands names for them, whose folder runs_dir lacks: their kept
    files written there (command.txt last, which makes a run finished), so a grid resumes from its committed archive. The names
    restored; a folder already there, even an unfinished run's, is left as it is, unless over_unfinished: then a folder with no
    command.txt of that command (a run stopped before it finished) gets the archive's files written into it."""
    if not os.path.exists(path):
        return []
    restored = []
    with tarfile.open(path, "r:xz") as tar:
        members = {member.name: member for member in tar.getmembers() if member.isfile()}
        for name, command in sorted(commands.items()):
            held = members.get(f"{name}/command.txt")
            folder = os.path.join(runs_dir, name)
            if held is None or (os.path.exists(folder) and not (over_unfinished and not holds_run(folder, command))):
                continue
            if tar.extractfile(held).read().decode().strip() != command:
                continue  # made by another command: the grid runs it again
            os.makedirs(folder, exist_ok=True)
            for kept in KEPT:
                if f"{name}/{kept}" in members:
                    write_file(os.path.join(folder, kept), tar.extractfile(members[f"{name}/{kept}"]).read(), replace=True)
            restored.append(name)
    return restored
