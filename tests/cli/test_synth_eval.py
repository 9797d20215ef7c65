"""``bayesbrdf synth`` and ``bayesbrdf eval``: round trips, agreement and bad input."""

import csv
import json
import re

import numpy as np
import pytest

from bayesbrdf.cli import main
from bayesbrdf.io.merl import read_merl
from bayesbrdf.io.synthetic import PRESETS
from bayesbrdf.physics.geometry import bin_angles, both_above_horizon, half_diff_to_io
from bayesbrdf.physics.lobes import evaluate


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_every_preset_synthesises_and_reads_back(preset, tmp_path, capsys):
    out = tmp_path / f"{preset}.binary"
    code, stdout, err = run(capsys, "synth", "--preset", preset, "--out", out, "--json")
    assert code == 0, err
    doc = json.loads(stdout)
    assert doc["out"] == str(out)
    assert doc["truth"]["preset"] == preset
    assert doc["truth"]["parameters"] == dict(PRESETS[preset].parameters)
    truth_file = tmp_path / f"{preset}.truth.json"
    assert json.loads(truth_file.read_text()) == doc["truth"]
    table = read_merl(out)
    above = both_above_horizon(*np.meshgrid(*bin_angles("centre"), indexing="ij"))
    for c in range(3):
        np.testing.assert_array_equal(table.mask[..., c], above)
    assert table.provenance["n_missing"] == 3 * np.count_nonzero(~above)
    # Read-back values are the noiseless model times log-normal noise of the preset's sigma.
    th, td, pd = bin_angles("centre")
    rng = np.random.default_rng(0)
    i, j, k = rng.integers(0, 90, 4000), rng.integers(0, 90, 4000), rng.integers(0, 180, 4000)
    keep = above[i, j, k]
    i, j, k = i[keep], j[keep], k[keep]
    p = PRESETS[preset]
    clean = evaluate(p.spec, p.parameters, th[i], td[j], pd[k])
    log_ratio = np.log(table.values[i, j, k] / clean)
    assert log_ratio.mean() == pytest.approx(-(p.noise**2) / 2, abs=5 * p.noise / np.sqrt(i.size))
    assert log_ratio.std() == pytest.approx(p.noise, rel=0.05)


def test_synth_params_reproduces_bytes_and_overrides(tmp_path, capsys):
    first = tmp_path / "a.binary"
    assert run(capsys, "synth", "--preset", "plastic", "--out", first, "--seed", "5")[0] == 0
    truth = json.loads((tmp_path / "a.truth.json").read_text())
    assert truth["seed"] == 5
    second = tmp_path / "b.binary"
    code, _, err = run(capsys, "synth", "--params", tmp_path / "a.truth.json", "--out", second)
    assert code == 0, err
    assert first.read_bytes() == second.read_bytes()
    assert (tmp_path / "a.truth.json").read_bytes() == (tmp_path / "b.truth.json").read_bytes()
    third = tmp_path / "c.binary"
    args = ("synth", "--params", tmp_path / "a.truth.json", "--out", third, "--noise", "0")
    assert run(capsys, *args)[0] == 0
    assert json.loads((tmp_path / "c.truth.json").read_text())["noise"] == 0.0
    assert third.read_bytes() != first.read_bytes()


def _bin_directions(rng, n=300):
    th, td, pd = bin_angles("centre")
    i, j, k = rng.integers(0, 90, n), rng.integers(0, 90, n), rng.integers(0, 180, n)
    wi, wo = half_diff_to_io(th[i], td[j], pd[k], phi_h=rng.uniform(0, 2 * np.pi, n))
    angles = np.column_stack(
        [
            np.arccos(np.clip(wi[:, 2], -1, 1)),
            np.arctan2(wi[:, 1], wi[:, 0]),
            np.arccos(np.clip(wo[:, 2], -1, 1)),
            np.arctan2(wo[:, 1], wo[:, 0]),
        ]
    )
    return (i, j, k), angles


def test_eval_agrees_with_synth_at_bin_angles(tmp_path, capsys):
    binary = tmp_path / "m.binary"
    args = ("synth", "--preset", "wavelength-inconsistent", "--noise", "0", "--out", binary)
    assert run(capsys, *args)[0] == 0
    (i, j, k), angles = _bin_directions(np.random.default_rng(3))
    directions = tmp_path / "d.csv"
    with open(directions, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["theta_i", "phi_i", "theta_o", "phi_o"])
        w.writerows(angles.tolist())
    out = tmp_path / "v.csv"
    params = tmp_path / "m.truth.json"
    code, _, err = run(capsys, "eval", "--params", params, "--directions", directions, "--out", out)
    assert code == 0, err
    with open(out) as fh:
        rows = list(csv.DictReader(fh))
    got = np.array([[float(r[c]) for c in "RGB"] for r in rows])
    np.testing.assert_allclose([float(r["theta_o"]) for r in rows], angles[:, 2], rtol=1e-15)
    table = read_merl(binary)
    expected = table.values[i, j, k]
    valid = table.mask[i, j, k, 0]
    assert valid.sum() > 100 and (~valid).sum() > 10
    np.testing.assert_allclose(got[valid], expected[valid], rtol=1e-9)
    assert np.all(got[~valid] == 0.0)
    # --json gives the same numbers; --model agreeing with the file is accepted.
    model = PRESETS["wavelength-inconsistent"].model
    code, stdout, _ = run(
        capsys, "eval", "--params", params, "--directions", directions, "--json", "--model", model
    )
    assert code == 0
    rows = json.loads(stdout)["rows"]
    np.testing.assert_allclose([r["G"] for r in rows], got[:, 1], rtol=1e-15)


def test_eval_parameters_only_file_and_stdout(tmp_path, capsys):
    params = tmp_path / "p.json"
    params.write_text(json.dumps({"parameters": {"kd_R": 0.5, "kd_G": 0.25, "kd_B": 1.0}}))
    directions = tmp_path / "d.csv"
    directions.write_text("phi_o,theta_o,phi_i,theta_i\n0.3,0.2,1.0,0.5\n0.0,1.7,0.0,0.1\n")
    code, stdout, err = run(
        capsys, "eval", "--model", "lambert", "--params", params, "--directions", directions
    )
    assert code == 0, err
    rows = list(csv.DictReader(stdout.splitlines()))
    assert list(rows[0]) == ["phi_o", "theta_o", "phi_i", "theta_i", "R", "G", "B"]
    np.testing.assert_allclose([float(rows[0][c]) for c in "RGB"], np.array([0.5, 0.25, 1]) / np.pi)
    assert [float(rows[1][c]) for c in "RGB"] == [0.0, 0.0, 0.0]  # θo > 90°


def _ggx_params(**changes):
    p = {"kd_R": 0.1, "kd_G": 0.1, "kd_B": 0.1, "alpha": 0.1, "ks": 1.0}
    p |= {"F0_R": 0.5, "F0_G": 0.5, "F0_B": 0.5}
    return {"parameters": {**p, **changes}}


RR = {"alpha": 0.1, "ks": 1.0, "F0_R": 0.5, "F0_G": 0.5, "F0_B": 0.5}
RR |= {"psd_A": 1e-5, "psd_b": 1.0, "psd_c": 1.0}


@pytest.mark.parametrize(
    ("model", "doc", "extra", "message"),
    [
        ("lambert+phong", _ggx_params(), (), "unknown effect 'phong'.*valid effects: lambert"),
        ("lambert+ggx", _ggx_params(), ("--fresnel", "fresnell"), "invalid choice: 'fresnell'"),
        ("lambert+ggx", {"parameters": {"kd_R": 0.1}}, (), "missing parameter 'kd_G'"),
        ("lambert+ggx", _ggx_params(eta=1.5), (), "unknown parameter 'eta'"),
        ("lambert+ggx", _ggx_params(alpha=0.0), (), "'alpha' = 0.0 out of range; needs > 0"),
        ("lambert+ggx", _ggx_params(alpha=-1), (), "'alpha' = -1.0 out of range"),
        ("lambert+ggx", _ggx_params(kd_G=-0.1), (), "'kd_G' = -0.1 out of range; needs >= 0"),
        ("ggx+rayleigh-rice", {"parameters": RR}, (), "'psd_c' = 1.0 out of range; needs > 1"),
        ("lambert+ggx", {"model": "lambert", **_ggx_params()}, (), "--model 'lambert\\+ggx' "),
        ("lambert+ggx", _ggx_params(), ("--wavelengths", "0.6,0.5"), "three values in µm"),
        ("lambert+ggx", {"parameter": {}}, (), "no 'parameters' object"),
    ],
)
def test_eval_bad_input(tmp_path, capsys, model, doc, extra, message):
    params = tmp_path / "p.json"
    params.write_text(json.dumps(doc))
    directions = tmp_path / "d.csv"
    directions.write_text("theta_i,phi_i,theta_o,phi_o\n0.1,0,0.2,3\n")
    out = tmp_path / "v.csv"
    argv = ("eval", "--model", model, "--params", params, "--directions", directions, "--out", out)
    code, stdout, err = run(capsys, *argv, *extra)
    assert code == 2
    assert err.startswith("bayesbrdf: error: ") and err.count("\n") == 1
    assert re.search(message, err), err
    assert not out.exists() and stdout == ""


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("theta_i,phi_i,theta_o\n0.1,0,0.2\n", "must be exactly theta_i, phi_i, theta_o, phi_o"),
        ("theta_i,phi_i,theta_o,phi_o,x\n0.1,0,0.2,3,1\n", "must be exactly"),
        ("theta_i,phi_i,theta_o,phi_o\n0.1,0,zero,3\n", "line 2: not a number"),
        ("theta_i,phi_i,theta_o,phi_o\n0.1,0,nan,3\n", "line 2: non-finite"),
        ("theta_i,phi_i,theta_o,phi_o\n0.1,0,0.2\n", "line 2: 3 values, expected 4"),
        ("theta_i,phi_i,theta_o,phi_o\n", "no rows"),
    ],
)
def test_eval_bad_directions(tmp_path, capsys, text, message):
    params = tmp_path / "p.json"
    params.write_text(json.dumps({"parameters": {"kd_R": 0.1, "kd_G": 0.1, "kd_B": 0.1}}))
    directions = tmp_path / "d.csv"
    directions.write_text(text)
    out = tmp_path / "v.csv"
    code, _, err = run(
        capsys,
        *("eval", "--model", "lambert", "--params", params, "--directions", directions),
        *("--out", out),
    )
    assert code == 2 and message in err, err
    assert not out.exists()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (("--preset", "gold"), "valid presets: metal-diffraction, plastic"),
        (("--preset", "plastic", "--noise", "-1"), "noise must be >= 0"),
        (("--params", "missing.json"), "no such file"),
    ],
)
def test_synth_bad_input_writes_nothing(tmp_path, capsys, monkeypatch, argv, message):
    monkeypatch.chdir(tmp_path)
    code, _, err = run(capsys, "synth", *argv, "--out", "x.binary")
    assert code == 2 and message in err, err
    assert list(tmp_path.iterdir()) == []


def test_synth_bad_params_file_and_missing_directory(tmp_path, capsys):
    bad = tmp_path / "t.json"
    truth = {"model": "lambert+ggx", **_ggx_params(ks=-1.0)}
    bad.write_text(json.dumps(truth))
    code, _, err = run(capsys, "synth", "--params", bad, "--out", tmp_path / "x.binary")
    assert code == 2 and "'ks' = -1.0 out of range" in err
    code, _, err = run(
        capsys, "synth", "--preset", "plastic", "--out", tmp_path / "nope" / "x.binary"
    )
    assert code == 2 and "does not exist" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.json"]
