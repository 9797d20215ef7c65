"""``eval --run RUN.nc [--draws N]`` and ``bb.evaluate(run=...)`` on a quick synthetic fit.

Oracles: the posterior means and draws read straight from the NetCDF file with xarray, the
model evaluated by :func:`bayesbrdf.physics.lobes.evaluate_directions`, and the predictive
moments computed here in numpy.
"""

import csv
import json
import re

import numpy as np
import pytest

import bayesbrdf as bb
from bayesbrdf.cli import main

CHEAP = dict(walkers=20, ensembles=2, chunk=20, max_steps=40, det_prior_weight=0.0, seed=2)
CHEAP_QUICK = dict(n_candidates=50, n_map_starts=1)
DIRECTIONS = [  # theta_i, phi_i, theta_o, phi_o (radians); the last one below the horizon
    (0.3, 0.0, 0.3, np.pi),
    (0.5, 0.2, 1.0, 2.5),
    (0.05, 1.0, 0.9, 4.0),
    (1.2, 0.0, 0.2, 0.0),
    (1.7, 0.0, 0.2, 0.0),
]


@pytest.fixture(scope="module")
def run_file(tmp_path_factory):
    """A short fit of the synthetic metal (lambert+ggx), written to NetCDF."""
    folder = tmp_path_factory.mktemp("evalrun")
    run = bb.fit(
        "synthetic:metal-no-diffraction", "lambert+ggx", quick=True, **CHEAP, **CHEAP_QUICK
    )
    path = run.to_netcdf(folder / "run.nc")
    d = folder / "d.csv"
    with open(d, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["theta_o", "phi_o", "theta_i", "phi_i"])  # any order
        w.writerows([(to, po, ti, pi) for ti, pi, to, po in DIRECTIONS])
    return path, d


def _unit(theta, phi):
    return np.stack(
        [np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=-1
    )


def _oracle(path):
    """Spec, names, pooled draws (walker-major), sigma0 draws and eps, read with xarray."""
    import xarray as xr

    with xr.open_datatree(path, engine="h5netcdf") as dt:
        attrs = dict(dt.attrs)
        post = dt["posterior"]
        spec = bb.ModelSpec.from_dict(json.loads(attrs["model"]))
        names = spec.parameter_names
        pooled = np.column_stack([post[n].values.reshape(-1) for n in names])
        sigma0 = post["sigma0"].values.reshape(-1)
    return spec, names, pooled, sigma0, float(attrs["eps"])


def _read(path):
    with open(path) as f:
        rows = list(csv.DictReader(f))
    return rows, np.array([[float(v) for v in r.values()] for r in rows])


def _eval(capsys, *argv):
    code = main(["eval", *argv])
    return code, *capsys.readouterr()


def test_run_output_is_the_posterior_mean_model(run_file, tmp_path, capsys):
    from bayesbrdf.physics.lobes import evaluate_directions

    path, d = run_file
    out = tmp_path / "rho.csv"
    code, _, err = _eval(capsys, "--run", str(path), "--directions", str(d), "--out", str(out))
    assert code == 0, err
    rows, values = _read(out)
    assert list(rows[0]) == ["theta_o", "phi_o", "theta_i", "phi_i", "R", "G", "B"]
    spec, names, pooled, _, _ = _oracle(path)
    mean = dict(zip(names, pooled.mean(axis=0), strict=True))
    dirs = np.array(DIRECTIONS)
    expected = evaluate_directions(
        spec, mean, _unit(dirs[:, 0], dirs[:, 1]), _unit(dirs[:, 2], dirs[:, 3])
    )
    np.testing.assert_allclose(values[:, 4:], expected, rtol=1e-12)
    assert np.all(values[:4, 4:] > 0) and np.all(values[4, 4:] == 0)


@pytest.mark.parametrize("noise", [True, False])
def test_draws_give_the_predictive_mean_and_sd(run_file, capsys, noise):
    from bayesbrdf.physics.lobes import evaluate_directions

    path, d = run_file
    n = 7
    argv = ["--run", str(path), "--directions", str(d), "--draws", str(n), "--json"]
    code, out, err = _eval(capsys, *argv, *([] if noise else ["--no-noise"]))
    assert code == 0, err
    doc = json.loads(out)
    assert doc["n_draws"] == n and doc["noise"] == ("sigma0" if noise else "none")
    got = np.array([[r[f"{c}_{k}"] for k in ("mean", "sd") for c in "RGB"] for r in doc["rows"]])

    spec, names, pooled, sigma0, eps = _oracle(path)
    idx = np.rint(np.arange(n) * (pooled.shape[0] - 1) / (n - 1)).astype(int)
    dirs = np.array(DIRECTIONS)
    wi, wo = _unit(dirs[:, 0], dirs[:, 1]), _unit(dirs[:, 2], dirs[:, 3])
    rho = np.array(
        [evaluate_directions(spec, dict(zip(names, x, strict=True)), wi, wo) for x in pooled[idx]]
    )
    if noise:
        # log(rho_new + eps) ~ Normal(log(rho_s + eps), sigma0_s^2): log-normal moments
        a, s2 = rho + eps, sigma0[idx, None, None] ** 2
        m1 = np.mean(a * np.exp(s2 / 2), axis=0)
        m2 = np.mean(a**2 * np.exp(2 * s2), axis=0)
        mean, sd = m1 - eps, np.sqrt(m2 - m1**2)
        mean[4], sd[4] = 0.0, 0.0  # below the horizon
    else:
        mean, sd = rho.mean(axis=0), rho.std(axis=0)
    np.testing.assert_allclose(got[:, :3], mean, rtol=1e-10, atol=1e-300)
    np.testing.assert_allclose(got[:, 3:], sd, rtol=1e-6, atol=1e-300)
    assert np.all(got[:4, 3:] > 0)
    if noise:  # sigma0 widens the predictive band beyond the model's own spread
        own = rho.std(axis=0)
        assert np.all(got[:4, 3:] > own[:4])


def test_the_api_gives_the_same_numbers(run_file):
    from bayesbrdf.physics.geometry import io_to_half_diff
    from bayesbrdf.physics.lobes import evaluate

    path, _ = run_file
    spec, names, pooled, _, _ = _oracle(path)
    dirs = np.array(DIRECTIONS[:4])
    th, _, td, pd = io_to_half_diff(_unit(dirs[:, 0], dirs[:, 1]), _unit(dirs[:, 2], dirs[:, 3]))
    rho = bb.evaluate(run=path, theta_h=th, theta_d=td, phi_d=pd)
    mean = dict(zip(names, pooled.mean(axis=0), strict=True))
    np.testing.assert_allclose(rho, evaluate(spec, mean, th, td, pd), rtol=1e-12)
    m, s = bb.evaluate(run=bb.read_run(path), theta_h=th, theta_d=td, phi_d=pd, draws=5)
    assert m.shape == s.shape == (4, 3) and np.all(s > 0)
    with pytest.raises(bb.BadInput, match="run= fixes the model"):
        bb.evaluate("lambert", {}, th, td, pd, run=path)
    with pytest.raises(bb.BadInput, match="draws= needs run="):
        bb.evaluate("lambert", {"kd_R": 1, "kd_G": 1, "kd_B": 1}, th, td, pd, draws=3)


def _edited_copy(path, tmp_path, **changes):
    import xarray as xr

    with xr.open_datatree(path, engine="h5netcdf") as dt:
        tree = dt.load()
    for key, value in changes.items():
        tree.attrs[key] = value
    out = tmp_path / "edited.nc"
    tree.to_netcdf(out, engine="h5netcdf")
    return out


def test_bad_runs_and_draws_are_one_line_errors_and_write_nothing(run_file, tmp_path, capsys):
    path, d = run_file
    model = json.loads(_oracle_model(path))
    unknown = _edited_copy(path, tmp_path, model=json.dumps({**model, "model": "lambert+foo"}))
    cases = [
        (["--run", str(d)], "is not a bayesbrdf run|cannot read run file"),
        (["--run", str(tmp_path / "none.nc")], "does not exist"),
        (["--run", str(unknown)], "cannot evaluate the run's model: unknown effect 'foo'"),
        (["--run", str(path), "--draws", "0"], "--draws must be >= 1"),
        (["--run", str(path), "--draws", "100000"], "draws must be an integer from 1 to"),
        (["--run", str(path), "--model", "lambert"], "drop --model"),
        (["--run", str(path), "--no-noise"], "--no-noise needs --draws"),
        (["--draws", "3"], "give --params"),
    ]
    out = tmp_path / "never.csv"
    for argv, message in cases:
        code, stdout, err = _eval(capsys, *argv, "--directions", str(d), "--out", str(out))
        assert code == 2, (argv, err)
        assert len(err.strip().splitlines()) == 1 and stdout == ""
        assert re.search(message, err), (argv, err)
        assert not out.exists()
    newer = _edited_copy(path, tmp_path, run_format=99)
    code, _, err = _eval(capsys, "--run", str(newer), "--directions", str(d))
    assert code == 2 and "run format 99" in err and "upgrade" in err
    student = _edited_copy(path, tmp_path, likelihood="student-t")
    code, _, err = _eval(capsys, "--run", str(student), "--directions", str(d), "--draws", "3")
    assert code == 2 and "normal likelihood only" in err and "--no-noise" in err
    argv = ["--run", str(student), "--directions", str(d), "--draws", "3", "--no-noise"]
    assert _eval(capsys, *argv)[0] == 0  # the model's own spread needs no noise model


def _oracle_model(path) -> str:
    import xarray as xr

    with xr.open_datatree(path, engine="h5netcdf") as dt:
        return str(dt.attrs["model"])
