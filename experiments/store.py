"""Where a report's runs are read from: the runs folder, or the compressed archive committed beside the report.

A report commits the data behind every number it prints: each run's episodes.csv, eval.csv, updates.csv, summary.json
and command.txt, in results/<suite>/runs.tar.xz. The archive is written reproducibly (sorted members, no times, no
owners, xz preset 9), so rewriting it from the same runs gives the same bytes, and --report-only on a clone with no
runs/ reads it instead of a runs folder.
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


def extract_archive(path: str) -> str:
    """The archive's runs in a new temporary folder (removed when the process ends), as a runs folder to read."""
    folder = tempfile.mkdtemp(prefix="stepscorer-runs-")
    import atexit
    import shutil

    atexit.register(shutil.rmtree, folder, True)
    with tarfile.open(path, "r:xz") as tar:
        tar.extractall(folder, filter="data")  # plain files only: a member can write nowhere else
    return folder
