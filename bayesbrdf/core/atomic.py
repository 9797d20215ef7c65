"""Where results go: an existing output folder, and atomic writes.

An atomic write goes to a temporary file beside the target, then is renamed onto it.
"""

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from bayesbrdf.core.errors import BadInput

__all__ = ["atomic_path", "output_folder"]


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
    previous complete file. The temporary file is removed on failure.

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
    fd, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        # mkstemp creates 0600 files; give the result the permissions a plain open() would.
        umask = os.umask(0)
        os.umask(umask)
        if tmp.exists():
            os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
