"""`fit` and `summarize` end to end on synthetic data with known truth (the quick tier)."""

import json
import os

import numpy as np
import pytest

from bayesbrdf.cli import main

CHEAP = [
    "--model", "lambert+ggx", "--walkers", "20", "--ensembles", "2", "--chunk", "20",
    "--det-prior-weight", "0",
]  # fmt: skip


def _run(capsys, argv):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """One quick fit of the diffraction preset with its generating model, shared by tests."""
    import contextlib
    import io

    out = tmp_path_factory.mktemp("fit") / "run.nc"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(
            [
                "fit", "synthetic:metal-diffraction", "--model", "lambert+ggx+diffraction",
                "--quick", "--seed", "3", "--out", str(out), "--json",
            ]
        )  # fmt: skip
    assert code == 0
    return out, json.loads(buf.getvalue())


def test_quick_fit_recovers_the_truth(quick_run):
    from bayesbrdf.io.synthetic import preset_truth

    _, s = quick_run
    truth = preset_truth("metal-diffraction")["parameters"]
    assert set(s["parameters"]) == set(truth) | {"sigma0"}
    for name, value in truth.items():
        p = s["parameters"][name]
        assert abs(p["mean"] - value) < 4 * p["sd"], (name, p, value)
        assert p["hdi_low"] <= p["mean"] <= p["hdi_high"]
    assert isinstance(s["converged"], bool)
    assert s["n_steps"] == 200
    assert s["loo"]["elpd"] < 0 or s["loo"]["elpd"] > 0  # a number, not None
    assert np.isfinite(s["loo"]["se"]) and s["loo"]["n_obs"] > 10_000
    mg = s["micro_geometry"]
    assert mg["available"] and mg["correlation_length"]["unit"] == "um"
    assert abs(mg["correlation_length"]["mean"] - truth["psd_b"]) < 0.05 * truth["psd_b"]


def test_run_file_is_a_plain_datatree(quick_run):
    import xarray as xr

    path, s = quick_run
    dt = xr.open_datatree(path, engine="h5netcdf")
    post = dt["posterior"]
    n_walkers = s["n_walkers"]
    assert post.sizes["chain"] == n_walkers
    assert sorted(set(post["ensemble"].values.tolist())) == [0, 1]
    ll = dt["log_likelihood"]["y"]
    assert ll.dtype == np.float32
    assert ll.sizes["chain"] * ll.sizes["draw"] <= 500
    assert ll.sizes["obs"] == dt["observed_data"]["y"].size
    for group in ("sample_stats", "observed_data", "constant_data"):
        assert group in dt.children


def test_summarize_reproduces_the_fit_summary(quick_run, capsys):
    path, s = quick_run
    code, out, err = _run(capsys, ["summarize", str(path), "--json"])
    assert code == 0, err
    again = json.loads(out)
    for name, p in s["parameters"].items():
        assert again["parameters"][name]["mean"] == pytest.approx(p["mean"], rel=1e-12)
    code, out, _ = _run(capsys, ["summarize", str(path)])
    assert code == 0 and "psd_b" in out and "micro-geometry" in out


def test_same_seed_same_draws(tmp_path, capsys):
    import xarray as xr

    draws = []
    for name in ("a.nc", "b.nc"):
        code, _, err = _run(
            capsys,
            ["fit", "synthetic:metal-no-diffraction", *CHEAP, "--max-steps", "40",
             "--seed", "7", "--out", str(tmp_path / name), "--json"],
        )  # fmt: skip
        assert code == 0, err
        draws.append(xr.open_datatree(tmp_path / name)["posterior"]["alpha"].values)
    np.testing.assert_array_equal(draws[0], draws[1])


def test_resume_continues_bitwise(tmp_path, capsys):
    import xarray as xr

    base = ["fit", "synthetic:metal-no-diffraction", *CHEAP, "--seed", "5", "--json"]
    h5 = tmp_path / "chains.h5"
    assert _run(capsys, [*base, "--max-steps", "40", "--backend", str(h5),
                         "--out", str(tmp_path / "part.nc")])[0] == 0  # fmt: skip
    assert _run(capsys, [*base, "--max-steps", "80", "--backend", str(h5), "--resume",
                         "--out", str(tmp_path / "resumed.nc")])[0] == 0  # fmt: skip
    assert _run(capsys, [*base, "--max-steps", "80", "--out", str(tmp_path / "whole.nc")])[0] == 0
    a = xr.open_datatree(tmp_path / "resumed.nc")["posterior"]
    b = xr.open_datatree(tmp_path / "whole.nc")["posterior"]
    assert a.sizes == b.sizes
    for name in ("alpha", "kd_R", "sigma0"):
        np.testing.assert_array_equal(a[name].values, b[name].values)


def test_resume_refuses_the_chains_of_another_source_before_any_work(tmp_path, capsys, monkeypatch):
    h5 = tmp_path / "chains.h5"
    first = ["fit", "synthetic:metal-no-diffraction", *CHEAP, "--max-steps", "20"]
    assert _run(capsys, [*first, "--backend", str(h5), "--out", str(tmp_path / "a.nc")])[0] == 0
    before = h5.read_bytes()

    def no_work(*args, **kwargs):
        raise AssertionError("the derivative test ran before the backend was checked")

    monkeypatch.setattr("bayesbrdf.fitting.reduce_table", no_work)
    other = ["fit", "synthetic:plastic", *CHEAP, "--max-steps", "40", "--backend", str(h5)]
    code, _, err = _run(capsys, [*other, "--resume", "--out", str(tmp_path / "b.nc")])
    assert code == 2
    line = _one_error_line(err)
    assert "its chains are of source 'synthetic:metal-no-diffraction'" in line
    assert "'synthetic:plastic'" in line
    assert h5.read_bytes() == before and not (tmp_path / "b.nc").exists()
    # the same source with another model: refused on the model
    model = [*first[:2], "--model", "lambert+beckmann", *CHEAP[2:], "--max-steps", "40"]
    code, _, err = _run(
        capsys, [*model, "--backend", str(h5), "--resume", "--out", str(tmp_path / "c.nc")]
    )
    assert code == 2 and "its chains are of model" in _one_error_line(err)
    # chains in other sampling coordinates (a backend of an older version): refused on them
    import h5py

    from bayesbrdf.inference.sampling import _FINGERPRINT

    with h5py.File(h5, "r+") as f:
        del f.attrs[f"{_FINGERPRINT}coordinates"]
    code, _, err = _run(
        capsys, [*first, "--backend", str(h5), "--resume", "--out", str(tmp_path / "d.nc")]
    )
    assert code == 2 and "its chains are of coordinates None" in _one_error_line(err)


def _one_error_line(err: str) -> str:
    """The one error line, last; stage lines ("bayesbrdf: loading ...") may come before it."""
    lines = err.strip().splitlines()
    errors = [ln for ln in lines if ln.startswith("bayesbrdf: error:")]
    assert len(errors) == 1 and lines[-1] == errors[0], err
    assert all(ln.startswith("bayesbrdf: ") for ln in lines), err
    return errors[0]


def test_empty_channel_is_refused(tmp_path, capsys):
    from bayesbrdf.io.merl import read_merl, write_merl
    from bayesbrdf.io.sources import open_source

    table = open_source("synthetic:metal-no-diffraction")
    mask = table.mask.copy()
    mask[..., 2] = False
    from dataclasses import replace

    path = tmp_path / "no-blue.binary"
    write_merl(path, replace(table, mask=mask, values=np.where(mask, table.values, 0.0), raw=None))
    assert not read_merl(path).mask[..., 2].any()
    before = sorted(os.listdir(tmp_path))
    code, _, err = _run(capsys, ["fit", str(path), *CHEAP, "--out", str(tmp_path / "r.nc")])
    assert code == 2
    assert "channel(s) B" in _one_error_line(err)
    assert sorted(os.listdir(tmp_path)) == before


def test_priors_file_with_an_unknown_name_is_refused(tmp_path, capsys):
    bad = tmp_path / "priors.toml"
    bad.write_text('[priors.psd_b]\nkind = "loguniform"\nlow = 0.1\nhigh = 10\n')
    code, _, err = _run(
        capsys,
        ["fit", "synthetic:metal-no-diffraction", *CHEAP, "--priors", str(bad),
         "--out", str(tmp_path / "r.nc")],
    )  # fmt: skip
    assert code == 2
    assert "psd_b" in _one_error_line(err)
    assert not (tmp_path / "r.nc").exists()


def test_summarize_refuses_a_foreign_netcdf(tmp_path, capsys):
    import xarray as xr

    foreign = tmp_path / "foreign.nc"
    xr.Dataset({"x": ("a", np.arange(3.0))}).to_netcdf(foreign, engine="h5netcdf")
    code, _, err = _run(capsys, ["summarize", str(foreign)])
    assert code == 2
    assert "foreign.nc" in _one_error_line(err)
    code, _, err = _run(capsys, ["summarize", str(tmp_path / "missing.nc")])
    assert code == 2
    _one_error_line(err)


def test_output_directory_must_exist(tmp_path, capsys):
    code, _, err = _run(
        capsys,
        ["fit", "synthetic:metal-no-diffraction", *CHEAP, "--out", str(tmp_path / "no" / "r.nc")],
    )
    assert code == 2
    assert "does not exist" in _one_error_line(err)


def test_quick_fit_with_surrogate_moves_recovers_the_truth(tmp_path, capsys):
    from bayesbrdf.inference.results import read_run, run_info
    from bayesbrdf.io.synthetic import preset_truth

    out = tmp_path / "sur.nc"
    code, stdout, err = _run(
        capsys,
        ["fit", "synthetic:metal-diffraction", "--model", "lambert+ggx+diffraction", "--quick",
         "--seed", "3", "--moves", "surrogate", "--out", str(out), "--json"],
    )  # fmt: skip
    assert code == 0, err
    s = json.loads(stdout)
    truth = preset_truth("metal-diffraction")["parameters"]
    for name, value in truth.items():
        p = s["parameters"][name]
        assert abs(p["mean"] - value) < 4 * p["sd"], (name, p, value)
    info = run_info(read_run(out))["sampling"]
    assert info["move_set"] == "surrogate" and info["pilot"] == 100
    # What a quick run guarantees is exactness (above), not the surrogate's efficiency: its
    # 75 x 26 pilot draws hold ~400-600 distinct points, about what the 159-coefficient noise
    # form needs (3 per coefficient), so the plain quadratic (91 coefficients) may stand in;
    # and its walkers are still relaxing at step 200, so the fit there need not settle (it
    # is then not used). Efficiency is measured by `bench peers` and the slow tier.
    for e in info["surrogates"]:
        assert [step for step, _ in e["fits"]] == [100, 200]
        if e["fitted"]:
            assert e["form"] in ("noise", "quadratic")
            assert e["n_points"] >= 3 * (91 if e["form"] == "quadratic" else 159)
    # the pilot's fits were tried, and transitions made with those that passed
    tried = [e for e in info["surrogates"] if e["trials"] and e["trials"][0][0] == 100]
    assert tried and all("transition_acceptance" in e for e in tried if e["trials"][0][1] > 0.05)


def test_surrogate_moves_need_more_steps_than_the_pilot(tmp_path, capsys):
    out = tmp_path / "r.nc"
    code, _, err = _run(
        capsys,
        ["fit", "synthetic:metal-no-diffraction", *CHEAP, "--moves", "surrogate",
         "--max-steps", "100", "--out", str(out)],
    )  # fmt: skip
    assert code == 2
    line = _one_error_line(err)
    assert "more steps than its pilot of 100; this fit has --max-steps 100" in line
    assert line == err.strip()  # refused before loading: no stage line
    assert not out.exists()


def test_an_interrupted_fit_says_where_its_chains_are_and_resumes(tmp_path):
    """A real SIGINT during sampling: exit 130, a line naming the backend, and a resume."""
    import signal
    import subprocess
    import sys

    h5 = tmp_path / "chains.h5"
    # DE + stretch: 560 steps to converge (19 s), where the surrogate needs 140 (10 s), so a
    # loaded machine cannot let the run finish before the signal lands
    argv = [sys.executable, "-m", "bayesbrdf", "fit", "synthetic:metal-no-diffraction", *CHEAP,
            "--moves", "de-stretch", "--backend", str(h5),
            "--out", str(tmp_path / "r.nc")]  # fmt: skip
    proc = subprocess.Popen([*argv, "--max-steps", "100000"], stderr=subprocess.PIPE, text=True)
    lines = []
    for line in proc.stderr:  # a line per convergence check: a chunk is stored
        lines.append(line)
        if "sampling: step" in line:
            proc.send_signal(signal.SIGINT)
            break
    err = "".join(lines) + proc.communicate(timeout=120)[1]
    assert proc.returncode == 130, err
    assert f"chains up to the last complete chunk are in {h5}" in err and "--resume" in err
    assert not (tmp_path / "r.nc").exists()
    again = subprocess.run(
        [*argv, "--max-steps", "400", "--resume"], capture_output=True, text=True, timeout=300
    )
    assert again.returncode == 0, again.stderr
    assert (tmp_path / "r.nc").exists()


def test_resume_skips_the_map_and_checks_the_sampler_settings_before_it(
    tmp_path, capsys, monkeypatch
):
    from bayesbrdf.inference import start

    base = ["fit", "synthetic:metal-no-diffraction", *CHEAP, "--seed", "5", "--json"]
    h5 = tmp_path / "chains.h5"
    assert _run(capsys, [*base, "--max-steps", "20", "--backend", str(h5),
                         "--out", str(tmp_path / "a.nc")])[0] == 0  # fmt: skip

    def no_map(*args, **kwargs):
        raise AssertionError("the MAP was searched again")

    monkeypatch.setattr(start, "find_map", no_map)
    before = h5.read_bytes()
    code, _, err = _run(capsys, [*base, "--seed", "6", "--max-steps", "40", "--backend", str(h5),
                                 "--resume", "--out", str(tmp_path / "b.nc")])  # fmt: skip
    assert code == 2 and "written with seed = 5, this run has seed = 6" in _one_error_line(err)
    assert h5.read_bytes() == before and not (tmp_path / "b.nc").exists()
    code, _, err = _run(capsys, [*base, "--max-steps", "40", "--backend", str(h5), "--resume",
                                 "--out", str(tmp_path / "c.nc")])  # fmt: skip
    assert code == 0, err
    assert "MAP: skipped, resuming the chains in" in err
