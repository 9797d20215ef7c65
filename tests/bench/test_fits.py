"""``bench fits --quick``: published fits and a run's model on the MERL reconstructions.

Oracle for a run's rows: the log-RMSE recomputed here from the run file (posterior means read
with xarray, the MAP from its attributes), the directions rebuilt from the bin angles with
:func:`bayesbrdf.physics.geometry.cos_theta_io`, and the model evaluated through the
direction-vector path :func:`bayesbrdf.physics.lobes.evaluate_directions`.
"""

import csv
import json

import numpy as np
import pytest

import bayesbrdf as bb
from bayesbrdf.bench.fits import QUICK_MATERIALS, QUICK_PHI_STEP
from bayesbrdf.cli import main

CHEAP = dict(walkers=20, ensembles=2, chunk=20, max_steps=40, det_prior_weight=0.0, seed=2)
CHEAP_QUICK = dict(n_candidates=50, n_map_starts=1)
MATERIAL = "gold-paint"  # not one of the quick materials: the run's material joins them


@pytest.fixture(scope="module")
def runs_dir(tmp_path_factory, data_dir):
    folder = tmp_path_factory.mktemp("runs")
    run = bb.fit(f"nbrdf:{MATERIAL}", "lambert+ggx", quick=True, **CHEAP, **CHEAP_QUICK)
    run.to_netcdf(folder / f"nbrdf-{MATERIAL}__lambert+ggx.nc")
    return folder


def _bench(capsys, *argv):
    code = main(["bench", "fits", "--quick", *argv])
    return code, *capsys.readouterr()


def _rows(path):
    with open(path) as f:
        lines = [ln for ln in f if not ln.startswith("#")]
    return list(csv.DictReader(lines))


def _oracle(run_path):
    """log-RMSE of the run's posterior mean and MAP, computed independently of the bench."""
    import xarray as xr

    from bayesbrdf.io.nbrdf import read_nbrdf
    from bayesbrdf.physics.geometry import bin_angles, cos_theta_io, half_diff_to_io
    from bayesbrdf.physics.lobes import evaluate_directions

    with xr.open_datatree(run_path, engine="h5netcdf") as dt:
        spec = bb.ModelSpec.from_dict(json.loads(dt.attrs["model"]))
        names = spec.parameter_names
        mean = {n: float(dt["posterior"][n].values.mean()) for n in names}
        map_ = {n: float(v) for n, v in json.loads(dt.attrs["map"]).items() if n in names}
    th, td, pd = bin_angles("centre")
    ih, id_, ip = np.meshgrid(
        np.arange(90), np.arange(90), np.arange(0, 180, QUICK_PHI_STEP), indexing="ij"
    )
    ci, co = cos_theta_io(th[ih], td[id_], pd[ip])
    keep = (ci > np.cos(np.radians(80))) & (co > np.cos(np.radians(80)))
    wi, wo = half_diff_to_io(th[ih][keep], td[id_][keep], pd[ip][keep])
    table = read_nbrdf(MATERIAL)
    src = table.values[ih[keep], id_[keep], ip[keep]]
    mask = table.mask[ih[keep], id_[keep], ip[keep]]
    out = {}
    for label, params in (("posterior mean", mean), ("MAP", map_)):
        rho = evaluate_directions(spec, params, wi, wo)
        r = (np.log(rho + 1e-3) - np.log(src + 1e-3))[mask]
        out[label] = float(np.sqrt(np.mean(r**2)))
    return out, int(mask.sum())


def test_quick_bench_scores_the_published_fits_and_the_run(runs_dir, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    code, stdout, err = _bench(capsys, "--runs", str(runs_dir), "--out", str(out))
    assert code == 0, err
    assert sorted(p.name for p in out.iterdir()) == ["fits.csv", "fits.json", "fits.png"]
    rows = _rows(out / "fits.csv")
    materials = [*QUICK_MATERIALS, MATERIAL]
    assert [r["material"] for r in rows[::2][: len(QUICK_MATERIALS)]] == list(QUICK_MATERIALS)
    published = [r for r in rows if r["estimate"] == "published"]
    assert {(r["material"], r["model"]) for r in published} == {
        (m, f) for m in materials for f in ("ABC (Löw 2012)", "SGD (Bagher 2012)")
    }
    ours = {r["estimate"]: r for r in rows if r["model"] == "lambert+ggx"}
    assert set(ours) == {"MAP", "posterior mean"}
    expected, n_values = _oracle(next(runs_dir.glob("*.nc")))
    for estimate, row in ours.items():
        assert row["material"] == MATERIAL and row["label"] == f"lambert+ggx ({estimate})"
        assert float(row["log_rmse"]) == pytest.approx(expected[estimate], rel=1e-5)
        assert int(row["n_values"]) == n_values
        assert row["converged"] == "0" and row["quick_run"] == "0" and row["n_steps"] == "40"
    header = (out / "fits.csv").read_text().splitlines()[:6]
    assert any("1 of 1 runs did NOT converge" in line for line in header)

    doc = json.loads((out / "fits.json").read_text())
    assert doc["n_materials"] == 4 and doc["quick"] is True
    for label, s in doc["summary"].items():
        values = [float(r["log_rmse"]) for r in rows if r["label"] == label]
        assert s["median_log_rmse"] == pytest.approx(float(np.median(values)), rel=1e-5)
        assert s["n_materials"] == len(values)
    best = min(float(r["log_rmse"]) for r in published if r["material"] == MATERIAL)
    mean_entry = doc["summary"]["lambert+ggx (posterior mean)"]
    assert mean_entry["share_le_better_published"] == float(expected["posterior mean"] <= best)
    assert mean_entry["n_converged"] == 0
    assert "lambert+ggx (posterior mean)" in stdout and "wrote png" in stdout


def test_bad_input_is_one_line_and_writes_nothing(runs_dir, tmp_path, capsys, data_dir):
    out = tmp_path / "out"
    out.mkdir()
    short = tmp_path / "abc.csv"
    lines = (data_dir / "fits" / "abc_low2012_params.csv").read_text().splitlines()
    short.write_text("\n".join(ln for ln in lines if not ln.startswith("green-plastic,")) + "\n")
    empty = tmp_path / "empty"
    empty.mkdir()
    notrun = tmp_path / "notrun"
    notrun.mkdir()
    (notrun / "x.nc").write_text("not a netcdf file")
    cases = [
        (
            ["--abc-table", str(short)],
            "no ABC .Löw 2012. fit for 1 of the 3 materials .green-plastic",
        ),
        (["--runs", str(tmp_path / "nowhere")], "runs folder .* does not exist"),
        (["--runs", str(empty)], "holds no .nc run file"),
        (["--runs", str(notrun)], "cannot read run file"),
        (["--runs", str(runs_dir), "--out", str(tmp_path / "missing")], "does not exist"),
        (["--phi-step", "0"], "--phi-step must be >= 1"),
    ]
    import re

    for argv, message in cases:
        full = argv if "--out" in argv else [*argv, "--out", str(out)]
        code, stdout, err = _bench(capsys, *full)
        assert code == 2, (argv, err)
        assert len(err.strip().splitlines()) == 1 and re.search(message, err), (argv, err)
        assert list(out.iterdir()) == []
