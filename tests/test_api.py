"""The public API of ``import bayesbrdf as bb``: lazy, light, and the same as the stages below."""

import doctest
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import bayesbrdf as bb
from bayesbrdf import api

CHEAP = dict(walkers=20, ensembles=2, chunk=20, max_steps=40, det_prior_weight=0.0, seed=2)
CHEAP_QUICK = dict(n_candidates=50, n_map_starts=1)


def test_importing_the_package_and_the_api_needs_numpy_only():
    code = (
        "import sys, bayesbrdf as bb, bayesbrdf.api; "
        "heavy = {'scipy', 'matplotlib', 'emcee', 'arviz_base', 'arviz_stats', 'arviz_plots', "
        "'xarray', 'numba', 'colour', 'dask', 'h5py'}; "
        "print(sorted({m.split('.')[0] for m in sys.modules} & heavy))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_every_public_name_resolves_to_what_its_stage_defines():
    from bayesbrdf.core.errors import BadInput
    from bayesbrdf.core.table import BRDFTable
    from bayesbrdf.fitting import FitOptions
    from bayesbrdf.physics.model import ModelSpec

    assert bb.BadInput is BadInput and bb.BRDFTable is BRDFTable
    assert bb.FitOptions is FitOptions and bb.ModelSpec is ModelSpec
    assert bb.fit is api.fit and bb.Run is api.Run and bb.plots.__name__ == "bayesbrdf.plots"
    assert set(bb.__all__) <= set(dir(bb))
    for name in bb.__all__:
        assert getattr(bb, name) is not None, name


def test_stage_modules_do_not_shadow_the_functions_of_the_same_purpose():
    import bayesbrdf.fitting  # noqa: F401  (sets bb.fitting, not bb.fit)
    import bayesbrdf.wavelength  # noqa: F401

    assert callable(bb.fit) and not isinstance(bb.fit, type(sys))
    assert callable(bb.wavelength_test) and callable(bb.derivative_test)


def test_an_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'fitt'"):
        bb.fitt  # noqa: B018


def test_unknown_options_are_refused_before_any_data_is_read(monkeypatch):
    def fail(*a, **k):
        raise AssertionError("the source was opened")

    monkeypatch.setattr(api, "open_source", fail)
    with pytest.raises(bb.BadInput, match="unknown option.*max_stepz.*fit options"):
        bb.fit("synthetic:metal-no-diffraction", "lambert+ggx", max_stepz=10)
    with pytest.raises(bb.BadInput, match="walkers"):
        bb.fit("synthetic:metal-no-diffraction", "lambert+ggx", walkers=3)
    with pytest.raises(bb.BadInput, match="walkers"):
        bb.wavelength_test("synthetic:metal-diffraction", "lambert+ggx", walkers=3)


def test_fit_equals_the_fitting_stage_and_round_trips_through_netcdf(tmp_path):
    from dataclasses import replace

    from bayesbrdf.fitting import FitOptions, fit_table, with_quick

    table = bb.open_source("synthetic:metal-no-diffraction")
    run = bb.fit(table, "lambert+ggx", quick=True, **CHEAP, **CHEAP_QUICK)
    opts = replace(with_quick(FitOptions()), **CHEAP, **CHEAP_QUICK)
    direct = fit_table(table, bb.ModelSpec.parse("lambert+ggx"), opts).run
    for name in ("alpha", "kd_G", "ks"):
        np.testing.assert_array_equal(run.posterior[name].values, direct["posterior"][name].values)
    assert isinstance(run, bb.Run) and isinstance(run.converged, bool)
    assert run.provenance["model"]["model"] == "lambert+ggx"
    text = repr(run)
    assert "lambert+ggx" in text and "alpha" in text and "converged" in text
    path = run.to_netcdf(tmp_path / "r.nc")
    again = bb.read_run(path)
    for name, p in run.summary["parameters"].items():  # the same draws, summed in another order
        q = again.summary["parameters"][name]
        assert q["mean"] == pytest.approx(p["mean"], rel=1e-12)
        assert q["hdi_low"] == p["hdi_low"] and q["hdi_high"] == p["hdi_high"]
    assert bb.summarize(again)["alpha"]["sd"] == pytest.approx(
        run.summary["parameters"]["alpha"]["sd"]
    )


def test_model_options_go_to_the_spec_and_fit_options_to_the_sampler(monkeypatch):
    seen = {}

    def fake_fit_table(table, spec, options, progress=None):
        seen.update(spec=spec, options=options)
        raise bb.BadInput("stop here")

    monkeypatch.setattr("bayesbrdf.fitting.fit_table", fake_fit_table)
    table = bb.open_source("synthetic:metal-no-diffraction")
    with pytest.raises(bb.BadInput, match="stop here"):
        bb.fit(table, "lambert+ggx", fresnel="dielectric", seed=7, quick=True)
    assert seen["spec"].fresnel == "dielectric" and seen["options"].seed == 7
    assert seen["options"].max_steps == 200  # the quick setting, under the explicit ones


@pytest.mark.parametrize(
    "module",
    [
        "bayesbrdf.api",
        "bayesbrdf.fitting",
        "bayesbrdf.physics.model",
        "bayesbrdf.core.data",
        "bayesbrdf.core.versions",
        "bayesbrdf.inference.schedule",
        "bayesbrdf.residuals",
    ],
)
def test_the_public_examples_run_as_doctests(module):
    import importlib

    result = doctest.testmod(importlib.import_module(module), optionflags=doctest.ELLIPSIS)
    assert result.attempted >= 1 and result.failed == 0


def test_a_checkout_named_bayesbrdf_does_not_shadow_the_package(tmp_path):
    """Python started beside a clone called ``bayesbrdf`` (no ``__init__.py`` at its root)."""
    root = Path(bb.__file__).resolve().parents[1]
    (tmp_path / "bayesbrdf").symlink_to(root, target_is_directory=True)
    code = "import bayesbrdf; print(bayesbrdf.__version__)"
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == bb.__version__


def test_progress_is_told_each_stage_of_a_fit():
    lines = []
    bb.fit(
        "synthetic:metal-no-diffraction",
        "lambert+ggx",
        quick=True,
        progress=lines.append,
        **CHEAP,
        **CHEAP_QUICK,
    )
    text = "\n".join(lines)
    for what in ("derivative test", "MAP", "sampling"):
        assert what in text, (what, lines)
    assert any("done in" in line for line in lines)
