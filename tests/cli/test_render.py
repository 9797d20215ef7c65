"""``bayesbrdf render`` end to end, and the posterior predictive maps of a real (tiny) run."""

import json

import numpy as np
import pytest
from matplotlib.image import imread

from bayesbrdf.cli import main
from bayesbrdf.core.errors import BadInput
from bayesbrdf.evaluation.render import (
    light_direction,
    local_directions,
    lookup_measured,
    sphere_normals,
    tonemap,
)
from bayesbrdf.fitting import FitOptions, fit_table
from bayesbrdf.inference.results import write_run
from bayesbrdf.io.sources import open_source
from bayesbrdf.physics.model import ModelSpec

NOISELESS = ["synthetic:metal-no-diffraction", "--synthetic-noise", "0"]


def run_cli(argv, capsys):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def listing(d):
    return sorted(p.name for p in d.iterdir())


@pytest.fixture(scope="module")
def tiny_fit(tmp_path_factory):
    """A short real fit of the noiseless metal (Lambert + GGX): ~20 s."""
    d = tmp_path_factory.mktemp("run")
    table = open_source("synthetic:metal-no-diffraction")
    options = FitOptions(
        walkers=0, ensembles=2, max_steps=40, chunk=20, n_candidates=50, n_map_starts=1
    )
    out = fit_table(table, ModelSpec.parse("lambert+ggx"), options)
    path = write_run(d / "tiny.nc", out.run)
    return path, out


def test_noiseless_truth_matches_measured(tmp_path, capsys):
    out = tmp_path / "spheres.png"
    argv = ["render", *NOISELESS, "--out", str(out), "--size", "64", "--json", "--bare"]
    code, stdout, err = run_cli(argv, capsys)
    assert code == 0, err
    j = json.loads(stdout)
    assert j["out"] == str(out) and j["model"] == "truth" and j["panels"] == ["measured", "model"]
    img = imread(out)
    assert img.shape[:2] == (64, 128) and j["shape"] == [64, 128, 3] and not j["labelled"]
    assert j["median_relative_difference"] < 0.02
    assert listing(tmp_path) == ["spheres.png"]

    # The left sphere is MERL's lookup, tone-mapped with the measured exposure and sRGB gamma.
    table = open_source(NOISELESS[0], synthetic_noise=0.0)
    n, inside = sphere_normals(64)
    light = light_direction(45.0, 0.0)
    lit = inside & (n @ light > 0)
    wi, wo = local_directions(n[lit], light)
    rho, ok = lookup_measured(table, wi, wo)
    expected = np.zeros((64, 64, 3))
    expected[lit] = tonemap(rho * wi[:, 2:3], j["exposure"])
    np.testing.assert_allclose(img[:, :64, :3], expected, atol=1.0 / 255 + 1e-6)
    # the spheres agree pixel by pixel where the tone curve does not clip
    left, right = img[:, :64, :3][lit], img[:, 64:, :3][lit]
    unclipped = (left < 0.99) & (right < 0.99) & (left > 0.05)
    assert np.median(np.abs(left - right)[unclipped]) < 0.02
    assert np.all(img[:, :64][~inside][:, :3] == 0) and np.all(img[:, 64:][~inside][:, :3] == 0)


def test_several_lights_stack_rows(tmp_path, capsys):
    out = tmp_path / "s.png"
    argv = ["render", *NOISELESS, "--out", str(out), "--size", "32", "--bare"]
    code, stdout, err = run_cli([*argv, "--light-angles", "45,0", "20,90", "60,200"], capsys)
    assert code == 0, err
    assert imread(out).shape[:2] == (96, 64)
    assert "written to" in stdout


def test_with_a_run_adds_the_sd_image(tiny_fit, tmp_path, capsys):
    run_path, _ = tiny_fit
    out = tmp_path / "post.png"
    argv = ["render", NOISELESS[0], "--run", str(run_path), "--out", str(out), "--size", "40"]
    argv.append("--bare")
    code, stdout, err = run_cli([*argv, "--draws", "16", "--json"], capsys)
    assert code == 0, err
    j = json.loads(stdout)
    assert j["panels"] == ["measured", "model", "sd"] and j["n_draws"] == 16
    assert j["model"] == "posterior mean" and j["run_source"] == NOISELESS[0]
    img = imread(out)
    assert img.shape[:2] == (40, 120)
    sd = img[:, 80:, :3]
    assert sd.max() > 0.5  # exposed on its own scale
    assert j["median_relative_difference"] < 0.05


def test_default_output_is_the_labelled_figure(tmp_path, capsys):
    """Titles, light angles and exposure are on the image (plots.plot_spheres draws them)."""
    out = tmp_path / "labelled.png"
    argv = ["render", *NOISELESS, "--out", str(out), "--size", "32", "--json"]
    code, stdout, err = run_cli([*argv, "--light-angles", "45,0", "30,90"], capsys)
    assert code == 0, err
    j = json.loads(stdout)
    img = imread(out)
    assert j["labelled"] and list(img.shape) == j["shape"]
    assert img.shape[0] > 2 * 32 and img.shape[1] > 2 * 32  # room for the labels
    assert listing(tmp_path) == ["labelled.png"]


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--size", "4"], "--size"),
        (["--light-angles", "95,0"], "θ"),
        (["--light-angles", "45"], "θ,φ"),
        (["--draws", "1"], "--draws"),
        (["--run", "missing.nc"], "does not exist"),
    ],
)
def test_bad_input_writes_nothing(tmp_path, capsys, extra, message):
    out = tmp_path / "x.png"
    code, _, err = run_cli(["render", *NOISELESS, "--out", str(out), *extra], capsys)
    assert code == 2
    assert err.startswith("bayesbrdf: error:") and message in err and len(err.splitlines()) == 1
    assert listing(tmp_path) == []


def test_bad_outputs_and_unknown_model(tmp_path, capsys):
    code, _, err = run_cli(["render", *NOISELESS, "--out", str(tmp_path / "x.jpg")], capsys)
    assert code == 2 and ".png" in err
    code, _, err = run_cli(["render", *NOISELESS, "--out", str(tmp_path / "no" / "x.png")], capsys)
    assert code == 2 and "does not exist" in err
    assert listing(tmp_path) == []


def test_real_source_needs_a_run(tmp_path, capsys, data_dir):
    code, _, err = run_cli(["render", "nbrdf:brass", "--out", str(tmp_path / "b.png")], capsys)
    assert code == 2 and "--run" in err
    assert listing(tmp_path) == []


def test_posterior_predictive_of_a_run(tiny_fit, tmp_path):
    from bayesbrdf.inference.results import read_run
    from bayesbrdf.plots import plot_ppc
    from bayesbrdf.prediction import reduced_predictive

    run_path, fit = tiny_fit
    run = read_run(run_path)
    pred = reduced_predictive(run, fit.reduced, n_draws=8)
    n_obs = run["observed_data"]["y"].size
    assert pred.observed.sum() == n_obs and pred.n_draws == 8
    np.testing.assert_allclose(pred.y[pred.observed], fit.reduced.y[pred.observed])
    # a fit of its own data leaves residuals of about one likelihood sd
    assert 0.5 < pred.summary()["z_rms"] < 2.0
    # the same maps when the reduced data are rebuilt from the run's provenance
    again = reduced_predictive(run, n_draws=8)
    np.testing.assert_allclose(again.m[again.observed], pred.m[pred.observed])
    fig = plot_ppc(pred)
    assert len([a for a in fig.axes if a.get_label() != "<colorbar>"]) == 9

    other = open_source("synthetic:metal-diffraction")
    from bayesbrdf.reduction import reduce_table

    with pytest.raises(BadInput, match="observed y"):
        reduced_predictive(run, reduce_table(other), n_draws=4)
