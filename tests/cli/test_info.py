"""``bayesbrdf info`` and the bad-input contract of sources (DESIGN §8), in-process."""

import json
import math
import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bayesbrdf.cli import main

N_CH = 90 * 90 * 180
SCALE = (1.0 / 1500.0, 1.15 / 1500.0, 1.66 / 1500.0)
REPO = Path(__file__).resolve().parents[2]


def header(dims=(90, 90, 180), order="<"):
    return struct.pack(f"{order}3i", *dims)


def offset(ih, jd, kp, c):
    return c * N_CH + kp + 180 * jd + 16200 * ih


def horizon_ok():
    th = (math.pi / 2) * ((np.arange(90) + 0.5) / 90) ** 2
    td = (np.arange(90) + 0.5) * (math.pi / 2) / 90
    pd = (np.arange(180) + 0.5) * math.pi / 180
    a = np.cos(th)[:, None, None] * np.cos(td)[None, :, None]
    b = np.sin(th)[:, None, None] * np.sin(td)[None, :, None] * np.cos(pd)[None, None, :]
    return (a - b > 0) & (a + b > 0)


@pytest.fixture(scope="module")
def planar():
    """A planar raw array: lognormal values, -1 below the horizon and for B at θd >= 45°."""
    rng = np.random.default_rng(11)
    raw = 1000.0 * rng.lognormal(0.0, 0.3, (3, 90, 90, 180))  # ρ ≈ 0.7/sr ≫ ε
    raw[:, ~horizon_ok()] = -1.0
    raw[2, :, 45:, :] = -1.0
    return raw


def listing(d: Path):
    return sorted((p.relative_to(d), p.stat().st_size) for p in d.rglob("*"))


def run_cli(argv, capsys):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def assert_bad_input(argv, capsys, names, *phrases):
    code, out, err = run_cli(argv, capsys)
    assert code == 2, err
    lines = err.splitlines()
    assert len(lines) == 1 and err.endswith("\n"), err
    assert lines[0].startswith("bayesbrdf: error: ")
    assert str(names) in lines[0]
    for p in phrases:
        assert p in lines[0], lines[0]
    assert out == ""
    return lines[0]


def test_info_json_against_the_file(tmp_path, planar, capsys):
    path = tmp_path / "m.binary"
    path.write_bytes(header() + planar.astype("<f8").tobytes())
    code, out, err = run_cli(["info", str(path), "--json"], capsys)
    assert code == 0 and err == ""
    doc = json.loads(out)
    assert doc["source"] == str(path) and doc["shape"] == [90, 90, 180, 3]
    assert doc["provenance"]["kind"] == "merl"
    for c, ch in enumerate("RGB"):
        valid = planar[c][planar[c] >= 0]
        assert math.isclose(doc["valid_fraction"][ch], valid.size / N_CH, rel_tol=1e-12)
        assert doc["n_valid"][ch] == valid.size
        assert math.isclose(doc["min"][ch], valid.min() * SCALE[c], rel_tol=1e-15)
        assert math.isclose(doc["max"][ch], valid.max() * SCALE[c], rel_tol=1e-15)
    assert doc["empty_channels"] == []
    # lognormal(0, 0.3) values: log noise 0.3 per bin, recovered by the mirror bins
    for ch in "RGB":
        assert 0.27 < doc["noise_level"][ch] < 0.33


def test_info_reports_an_empty_channel(tmp_path, planar, capsys):
    raw = planar.copy()
    raw[1] = -1.0
    path = tmp_path / "nogreen.binary"
    path.write_bytes(header() + raw.tobytes())
    code, out, _ = run_cli(["info", str(path), "--json"], capsys)
    doc = json.loads(out)
    assert code == 0 and doc["empty_channels"] == ["G"]
    assert doc["min"]["G"] is None and doc["max"]["G"] is None and doc["valid_fraction"]["G"] == 0
    assert doc["noise_level"]["G"] is None
    code, out, _ = run_cli(["info", str(path)], capsys)
    assert code == 0 and "empty channels: G" in out
    assert "R " in out and "valid" in out


def test_allow_nonfinite_masks_instead(tmp_path, planar, capsys):
    raw = planar.copy()
    raw[0, 3, 4, 5] = np.nan
    raw[1, 1, 2, 3] = np.inf
    path = tmp_path / "nan.binary"
    path.write_bytes(header() + raw.tobytes())
    before = listing(tmp_path)
    assert_bad_input(["info", str(path)], capsys, path, "2 non-finite", "(3, 4, 5, R)")
    assert listing(tmp_path) == before
    code, out, _ = run_cli(["info", str(path), "--json", "--allow-nonfinite"], capsys)
    doc = json.loads(out)
    assert code == 0 and doc["provenance"]["n_nonfinite"] == 2
    assert doc["n_valid"]["R"] == int((planar[0] >= 0).sum()) - 1


BAD_FILES = {
    "empty": (lambda full: b"", ("empty file",)),
    "truncated": (lambda full: full[:-1000], ("truncated", "1000 bytes missing")),
    "short": (lambda full: full[:10], ("truncated",)),
    "trailing": (lambda full: full + b"x" * 8, ("8 trailing bytes",)),
    "dims": (lambda full: header((180, 90, 90)) + full[12:], ("wrong header dims (180, 90, 90)",)),
    "bigendian": (lambda full: header(order=">") + full[12:], ("big-endian header",)),
}


@pytest.mark.parametrize("kind", sorted(BAD_FILES))
def test_bad_files_exit_2_one_line_nothing_written(kind, tmp_path, planar, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    make, phrases = BAD_FILES[kind]
    path = tmp_path / f"{kind}.binary"
    path.write_bytes(make(header() + planar.tobytes()))
    before = listing(tmp_path)
    assert_bad_input(["info", str(path), "--json"], capsys, path, *phrases)
    assert listing(tmp_path) == before


def test_missing_path_and_directory(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "adir").mkdir()
    before = listing(tmp_path)
    missing = tmp_path / "absent.binary"
    assert_bad_input(["info", str(missing)], capsys, missing, "no such file")
    assert_bad_input(["info", str(tmp_path / "adir")], capsys, tmp_path / "adir", "directory")
    assert listing(tmp_path) == before


def test_weights_absent(tmp_path, capsys, monkeypatch):
    from bayesbrdf.core import data

    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("BAYESBRDF_DATA", raising=False)
    monkeypatch.setattr(data, "default_data_home", lambda: None)  # no shared/data beside us
    line = assert_bad_input(["info", "nbrdf:brass"], capsys, "merl_nbrdf.npz", "BAYESBRDF_DATA")
    assert "--nbrdf-weights" in line
    nope = tmp_path / "nope.npz"
    assert_bad_input(["info", "nbrdf:brass", "--nbrdf-weights", str(nope)], capsys, nope)
    monkeypatch.setenv("BAYESBRDF_DATA", str(tmp_path))
    expected = tmp_path / "nbrdf" / "merl_nbrdf.npz"
    assert_bad_input(["info", "nbrdf:brass"], capsys, expected, "BAYESBRDF_DATA")
    assert listing(tmp_path) == []


@pytest.mark.data
def test_unknown_nbrdf_name(data_dir, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    weights = data_dir / "nbrdf" / "merl_nbrdf.npz"
    monkeypatch.setenv("BAYESBRDF_DATA", str(data_dir))
    line = assert_bad_input(["info", "nbrdf:bras"], capsys, weights, "close matches")
    assert "brass" in line
    assert listing(tmp_path) == []


def test_usage_error_is_exit_2(capsys):
    code, _, err = run_cli(["info"], capsys)
    assert code == 2 and len(err.splitlines()) == 1


@pytest.mark.data
def test_console_entry_info_nbrdf_brass(data_dir, tmp_path):
    script = Path(sys.executable).with_name("bayesbrdf")
    if script.exists():
        cmd = [str(script)]
    else:  # package not pip-installed: the same entry point through the interpreter
        cmd = [sys.executable, "-c", "import sys; from bayesbrdf.cli import main; sys.exit(main())"]
    env = {**os.environ, "BAYESBRDF_DATA": str(data_dir)}
    proc = subprocess.run(
        [*cmd, "info", "nbrdf:brass", "--json"],
        capture_output=True,
        text=True,
        env=env,
        cwd=REPO,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["source"] == "nbrdf:brass" and doc["provenance"]["name"] == "brass"
    assert doc["shape"] == [90, 90, 180, 3] and doc["empty_channels"] == []
    share_above = horizon_ok().mean()
    for ch in "RGB":
        assert 0.9 * share_above < doc["valid_fraction"][ch] <= share_above
        assert 0 <= doc["min"][ch] < doc["max"][ch] and doc["max"][ch] > 100
    assert list(tmp_path.iterdir()) == []


def test_light_imports():
    code = (
        "import sys, bayesbrdf, bayesbrdf.cli.info, bayesbrdf.io.sources, bayesbrdf.reduction\n"
        "heavy = ('emcee', 'arviz', 'colour', 'matplotlib', 'numba', 'dask')\n"
        "print([m for m in sys.modules if m.split('.')[0] in heavy])"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, check=True
    ).stdout
    assert out.strip() == "[]"
