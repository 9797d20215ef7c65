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
