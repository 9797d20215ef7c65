"""Output folders and atomic writes."""

import pytest

from bayesbrdf.core.atomic import atomic_path, output_folder
from bayesbrdf.core.errors import BadInput


def test_output_folder_must_exist(tmp_path):
    assert output_folder(None) is None
    assert output_folder(str(tmp_path)) == tmp_path
    with pytest.raises(BadInput, match="missing does not exist; create it first"):
        output_folder(tmp_path / "missing")
    assert not (tmp_path / "missing").exists()


def test_a_failed_atomic_write_leaves_the_old_file(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("new, half written")
        raise RuntimeError("killed")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]  # no temporary left behind
    with atomic_path(target) as tmp:
        tmp.write_text("new")
    assert target.read_text() == "new"


def test_the_file_is_flushed_before_the_rename_and_the_directory_after(tmp_path, monkeypatch):
    import os

    events = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        events.append(("fsync", os.path.isdir(f"/proc/self/fd/{fd}")))
        real_fsync(fd)

    def replace(a, b):
        events.append(("replace", None))
        real_replace(a, b)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    with atomic_path(tmp_path / "out.txt") as tmp:
        tmp.write_text("data")
    assert events == [("fsync", False), ("replace", None), ("fsync", True)]
    assert (tmp_path / "out.txt").read_text() == "data"


def test_a_temporary_left_by_a_killed_writer_is_removed_by_the_next_write(tmp_path):
    import signal
    import subprocess
    import sys

    target = tmp_path / "summary.csv"
    code = (
        "import os, signal, sys\n"
        "from bayesbrdf.core.atomic import atomic_path\n"
        "with atomic_path(sys.argv[1]) as tmp:\n"
        "    tmp.write_text('half')\n"
        "    os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code, str(target)], capture_output=True)
    assert proc.returncode == -signal.SIGKILL
    left = [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
    assert len(left) == 1 and not target.exists()
    # a temporary of a process that still runs (this one) is not touched
    with atomic_path(target) as mine:
        with atomic_path(target) as tmp:
            tmp.write_text("inner")
        assert mine.exists()
        mine.write_text("outer")
    assert target.read_text() == "outer"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.csv"]
