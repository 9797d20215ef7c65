"""Small synthetic inputs of the figures: runs, derivative tests, predictive checks, renderings."""

import json
from dataclasses import replace

import matplotlib
import numpy as np
import pytest

from bayesbrdf.core.table import BRDFTable
from bayesbrdf.dettest.derivatives import compute_dettest
from bayesbrdf.evaluation.render import Rendering
from bayesbrdf.physics.geometry import bin_angles, both_above_horizon
from bayesbrdf.prediction import Predictive
from bayesbrdf.reduction import reduce_table

matplotlib.use("Agg")

NAMES = ("alpha", "psd_b", "F0_R", "sigma0")
TRUTH = {"alpha": 0.08, "psd_b": 2.0, "F0_R": 0.9}


@pytest.fixture(autouse=True)
def _close_pyplot_figures():
    """arviz-plots draws through pyplot: release its figures after each test."""
    yield
    import matplotlib.pyplot as plt

    plt.close("all")


def fake_run(*, n_ens=2, walkers=5, draws=60, truth=True, seed=0, shift=None):
    """A run DataTree with the layout of bayesbrdf.inference.results (posterior + attrs).

    ``shift`` moves ensemble ``e``'s ``alpha`` by ``shift * e`` (disagreeing ensembles).
    """
    import xarray as xr

    rng = np.random.default_rng(seed)
    n_chain = n_ens * walkers
    ens = np.repeat(np.arange(n_ens), walkers)
    centre = {"alpha": 0.08, "psd_b": 2.0, "F0_R": 0.9, "sigma0": 0.01}
    scale = {"alpha": 1e-3, "psd_b": 0.05, "F0_R": 0.01, "sigma0": 1e-3}
    data = {n: centre[n] + scale[n] * rng.standard_normal((n_chain, draws)) for n in NAMES}
    if shift:
        data["alpha"] = data["alpha"] + shift * ens[:, None]
    post = xr.Dataset(
        {n: (("chain", "draw"), v) for n, v in data.items()},
        coords={"chain": np.arange(n_chain), "draw": np.arange(draws), "ensemble": ("chain", ens)},
    )
    attrs = {"source": "synthetic:test", "json_attrs": json.dumps(["truth"] if truth else [])}
    if truth:
        attrs["truth"] = json.dumps({"parameters": TRUTH})
    return xr.DataTree.from_dict({"/": xr.Dataset(attrs=attrs), "posterior": post})


@pytest.fixture(scope="session")
def make_run():
    """:func:`fake_run`, as a fixture (test modules cannot import this conftest)."""
    return fake_run


def _dettest(noise: float, empty_blue: bool, name: str):
    th, td, pd = bin_angles()
    th3, td3 = th[:, None, None], td[None, :, None]
    above = both_above_horizon(th3, td3, pd[None, None, :])
    x = 2.0 * np.sin(th3) * np.cos(td3)
    rho = 0.05 + np.exp(-(np.tan(th3) ** 2) / 0.02) + 0.5 * (1.0 + (3.0 * x) ** 2) ** -1.5
    rho = np.broadcast_to(rho[..., None], (90, 90, 180, 3))
    if noise:
        rho = rho * np.exp(noise * np.random.default_rng(2).standard_normal(rho.shape))
    mask = np.broadcast_to(above[..., None], rho.shape).copy()
    if empty_blue:
        mask[..., 2] = False  # an empty channel must still draw (all grey)
    red = reduce_table(BRDFTable(values=np.where(mask, rho, 0.0), mask=mask))
    return compute_dettest(red, name=name)


@pytest.fixture(scope="session")
def dettest_pair():
    """Two derivative tests of a noiseless table whose blue channel is empty."""
    res = _dettest(0.0, True, "first")
    return [res, replace(res, name="second")]


@pytest.fixture(scope="session")
def dettest_noisy():
    """A derivative test of a 1 % noisy table, every channel measured."""
    return _dettest(0.01, False, "s")


@pytest.fixture(scope="session")
def predictive():
    """A predictive check with a cut θd range and a few unobserved blue cells."""
    th, td, _ = bin_angles()
    rng = np.random.default_rng(3)
    observed = np.zeros((90, 90, 3), dtype=bool)
    observed[:, :70, :] = True
    observed[:5, :, 2] = False
    y = np.where(
        observed, np.log(0.1 + np.cos(td)[None, :, None] + 0.0 * th[:, None, None]), np.nan
    )
    m = np.where(observed, y + 0.01 * rng.standard_normal(y.shape), np.nan)
    s = np.where(observed, 0.01, np.nan)
    return Predictive(
        theta_h=th, theta_d=td, y=y, m=m, m_sd=np.where(observed, 1e-3, np.nan), s=s,
        z=(y - m) / s, observed=observed, n_draws=8, name="synthetic:test",
    )  # fmt: skip


@pytest.fixture(scope="session")
def make_rendering():
    """A factory of two-light renderings, with or without the sd panel."""
    return _rendering


def _rendering(with_sd=True):
    rng = np.random.default_rng(0)
    shape = (2, 16, 16, 3)
    lit = np.zeros(shape[:3], dtype=bool)
    lit[:, 4:12, 4:12] = True
    meas = np.where(lit[..., None], rng.random(shape), 0.0)
    return Rendering(
        measured=meas, model=meas * 1.01, sd=meas * 0.01 if with_sd else None, lit=lit,
        measured_valid=lit, lights=((45.0, 0.0), (30.0, 90.0)), exposure=1.25, sd_exposure=62.5,
        model_label="posterior mean", source="synthetic:x", n_draws=8 if with_sd else 0,
    )  # fmt: skip
