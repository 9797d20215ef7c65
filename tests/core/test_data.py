"""The data home: argument > BAYESBRDF_DATA > a shared/data folder beside the checkout."""

from pathlib import Path

import pytest

from bayesbrdf.core import data
from bayesbrdf.core.data import ENV_VAR, default_data_home, get_data_home
from bayesbrdf.core.errors import BadInput


def test_argument_wins_over_the_environment(tmp_path, monkeypatch):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    monkeypatch.setenv(ENV_VAR, str(tmp_path / "b"))
    assert get_data_home(tmp_path / "a") == tmp_path / "a"
    assert get_data_home(str(tmp_path / "a")) == tmp_path / "a"


def test_environment_wins_over_the_default(tmp_path, monkeypatch):
    monkeypatch.setenv(ENV_VAR, str(tmp_path))
    monkeypatch.setattr(data, "default_data_home", lambda: Path("/elsewhere"))
    assert get_data_home() == tmp_path
    assert get_data_home("") == tmp_path  # an empty argument counts as not given


def test_default_when_nothing_is_set(tmp_path, monkeypatch):
    monkeypatch.delenv(ENV_VAR, raising=False)
    monkeypatch.setattr(data, "default_data_home", lambda: tmp_path)
    assert get_data_home() == tmp_path
    monkeypatch.setenv(ENV_VAR, "")  # empty: not set
    assert get_data_home() == tmp_path


def test_nothing_found_is_one_line_saying_how_to_fix_it(monkeypatch):
    monkeypatch.delenv(ENV_VAR, raising=False)
    monkeypatch.setattr(data, "default_data_home", lambda: None)
    with pytest.raises(BadInput) as e:
        get_data_home()
    msg = str(e.value)
    assert "\n" not in msg and ENV_VAR in msg and "shared/data" in msg
    assert "--" not in msg  # a library error names no command-line flag


def test_missing_folders_are_named(tmp_path, monkeypatch):
    absent = tmp_path / "absent"
    with pytest.raises(BadInput, match="absent.*does not exist"):
        get_data_home(absent)
    monkeypatch.setenv(ENV_VAR, str(absent))
    with pytest.raises(BadInput, match=f"from {ENV_VAR}.*does not exist; set {ENV_VAR}"):
        get_data_home()
    f = tmp_path / "file"
    f.write_text("")
    with pytest.raises(BadInput, match="is not a folder"):
        get_data_home(f)


def test_default_is_the_folder_beside_the_checkout():
    root = Path(data.__file__).resolve().parents[2]
    expected = root.parent / "shared" / "data"
    found = default_data_home()
    if (root / "pyproject.toml").is_file() and expected.is_dir():
        assert found == expected
    else:
        assert found is None


def test_nbrdf_weights_use_the_data_home(tmp_path, monkeypatch):
    from bayesbrdf.io.nbrdf import DEFAULT_WEIGHTS, nbrdf_weights_path

    monkeypatch.delenv(ENV_VAR, raising=False)
    monkeypatch.setattr(data, "default_data_home", lambda: tmp_path)
    with pytest.raises(BadInput) as e:
        nbrdf_weights_path()
    assert str(tmp_path / DEFAULT_WEIGHTS) in str(e.value) and "--" not in str(e.value)
    (tmp_path / DEFAULT_WEIGHTS).parent.mkdir()
    (tmp_path / DEFAULT_WEIGHTS).write_bytes(b"")
    assert nbrdf_weights_path() == tmp_path / DEFAULT_WEIGHTS
    monkeypatch.setattr(data, "default_data_home", lambda: None)
    with pytest.raises(BadInput) as e:
        nbrdf_weights_path()
    assert ENV_VAR in str(e.value) and "nbrdf_weights=PATH" in str(e.value)


def test_nbrdf_weights_name_a_missing_environment_folder(tmp_path, monkeypatch):
    from bayesbrdf.io.nbrdf import nbrdf_weights_path

    monkeypatch.setenv(ENV_VAR, str(tmp_path / "absent"))
    with pytest.raises(BadInput) as e:
        nbrdf_weights_path()
    assert f"{ENV_VAR}={tmp_path / 'absent'} is not a folder" in str(e.value)
