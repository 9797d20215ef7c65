"""Where results go: an existing output folder, and atomic writes.

An atomic write goes to a temporary file beside the target, which is flushed to disk
(``fsync``), renamed onto the target, and the directory entry flushed too: after a crash or a
power cut the target is the old complete file or the new one. The temporary file's name says
which host and process made it (``.NAME.HOST.PID.XXXX.tmp``); one that a killed process left
behind is removed by the next atomic write to the same target on that host.
"""

import contextlib
import glob
import os
import socket
import tempfile
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path

from bayesbrdf.core.errors import BadInput

__all__ = ["atomic_path", "output_folder", "write_rows_csv"]


def output_folder(out: str | os.PathLike | None) -> Path | None:
    """``out`` as a Path, checked to be an existing folder (None stays None).

    Raises
    ------
    BadInput
        When ``out`` is not an existing folder.
    """
    if out is None:
        return None
    folder = Path(out)
    if not folder.is_dir():
        raise BadInput(f"output folder {folder} does not exist; create it first")
    return folder


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` if the block succeeds.

    A failure (or a kill) inside the block leaves ``path`` as it was: either absent or the
    previous complete file. The temporary file is removed on failure, and a temporary left by
    a killed process is removed by the next write to ``path``.

    Parameters
    ----------
    path : str or os.PathLike
        The final destination.

    Yields
    ------
    pathlib.Path
        Where to write. It lives in the destination's directory, so the rename is atomic.
    """
    path = Path(path)
    _remove_stale(path)
    prefix = f".{path.name}.{_HOST}.{os.getpid()}."
    fd, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=prefix, suffix=".tmp")
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        # mkstemp creates 0600 files; give the result the permissions a plain open() would.
        umask = os.umask(0)
        os.umask(umask)
        if tmp.exists():
            os.chmod(tmp, 0o666 & ~umask)
            _fsync(tmp, os.O_RDONLY)
        os.replace(tmp, path)
        if os.name == "posix":  # the new directory entry too (not possible on Windows)
            _fsync(path.parent, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    finally:
        tmp.unlink(missing_ok=True)


_HOST = "".join(c if c.isalnum() or c == "-" else "_" for c in socket.gethostname()) or "host"


def _fsync(path: Path, flags: int) -> None:
    fd = os.open(path, flags)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _remove_stale(path: Path) -> None:
    """Remove temporaries of ``path`` made on this host by processes that no longer run."""
    for tmp in path.parent.glob(f".{glob.escape(path.name)}.{_HOST}.*.tmp"):
        pid = tmp.name[len(f".{path.name}.{_HOST}.") :].split(".", 1)[0]
        if pid.isdigit() and not _alive(int(pid)):
            tmp.unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def write_rows_csv(
    path: str | os.PathLike,
    fields: Sequence[str],
    rows: Iterable[Mapping],
    *,
    comments: Sequence[str] = (),
) -> Path:
    """Write ``rows`` (mappings of ``fields``) as a CSV, atomically, after ``# comment`` lines.

    Lines end in a bare newline (no carriage return); missing fields are left empty.
    """
    import csv

    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        for line in comments:
            f.write(f"# {line}\n")
        writer = csv.DictWriter(f, fieldnames=list(fields), lineterminator="\n", restval="")
        writer.writeheader()
        writer.writerows(rows)
    return path
