"""Plans of the tabulated NDF against an independent all-bins numpy evaluation.

The oracle: :func:`bayesbrdf.physics.lobes.evaluate_components` (the spline's D, the masking
of :mod:`bayesbrdf.physics.tabulated` by its cubic ``cos θ Λ`` table) at every valid φd bin of
every cell, averaged per cell and channel exactly as the data are. The plan instead uses its
per-row Gauss rules and a linear ``cos θ Λ`` grid; DESIGN §2.7 asks for 1e-3 in log ρ in every
cell.
"""

import numpy as np
import pytest

from bayesbrdf.bench.likelihood import bench_reduced
from bayesbrdf.evaluation.plan import DirectionScene, ReducedScene, compile_plan
from bayesbrdf.inference.priors import default_priors
from bayesbrdf.physics import lobes
from bayesbrdf.physics.model import ModelSpec
from bayesbrdf.physics.ndf import ggx_d
from bayesbrdf.physics.tabulated import spline_ndf

MODEL = "lambert+tabulated+diffraction"


def _walkers(spec: ModelSpec, n_prior: int, seed: int) -> np.ndarray:
    """Prior draws of every parameter, plus one walker whose spline is a GGX (α = 0.08)."""
    prior = default_priors(spec.parameter_names)
    theta = prior.sample(np.random.default_rng(seed), n_prior + 1)
    coef = spline_ndf(spec.ndf_knots).fit(lambda th: np.log(ggx_d(np.cos(th), 0.08)))
    cols = [spec.parameter_names.index(n) for n in spec.ndf_coefficient_names]
    theta[-1, cols] = coef
    return theta


def _all_bins(spec, reduced, scene, theta_row) -> np.ndarray:
    """(n, 3) mean of ρ over each cell's valid bins (per channel), by physics.lobes."""
    p = dict(zip(spec.parameter_names, theta_row, strict=True))
    ih, jd = scene.cells[:, 0], scene.cells[:, 1]
    bins = np.asarray(reduced.bins, dtype=bool)[ih, jd]  # (n, 180, 3)
    rho = lobes.evaluate(
        spec, p, scene.theta_h[:, None], scene.theta_d[:, None], reduced.phi_d[None, :]
    )
    return (rho * bins).sum(axis=1) / np.maximum(bins.sum(axis=1), 1)


def _check_every_cell(spec, reduced, theta, tol=1e-3):
    scene = ReducedScene(reduced)
    plan = compile_plan(spec, scene, eps=reduced.eps)
    rho = plan.evaluate(theta)
    assert np.all(np.isfinite(rho)) and np.all(rho >= 0)
    mask = scene.channel_mask
    worst = 0.0
    for w in range(theta.shape[0]):
        ref = _all_bins(spec, reduced, scene, theta[w])
        err = np.abs(np.log(rho[w] + reduced.eps) - np.log(ref + reduced.eps))[mask]
        worst = max(worst, float(err.max()))
    assert worst <= tol, worst
    return plan


@pytest.fixture(scope="module")
def synthetic_reduced():
    return bench_reduced()


def test_exact_in_every_cell_of_a_synthetic_table(synthetic_reduced):
    spec = ModelSpec.parse(MODEL)
    plan = _check_every_cell(spec, synthetic_reduced, _walkers(spec, 2, seed=5))
    # The Gauss rules are what makes it cheap: a few nodes per row on average.
    counts = np.diff(plan._samples.node_ptr)
    assert counts.mean() < 12


@pytest.mark.slow
def test_exact_in_every_cell_of_alum_bronze(data_dir):
    from bayesbrdf.io.sources import open_source
    from bayesbrdf.reduction import reduce_table

    reduced = reduce_table(open_source("nbrdf:alum-bronze"))
    spec = ModelSpec.parse(MODEL, masking="separable", ndf_knots=8)
    _check_every_cell(spec, reduced, _walkers(spec, 2, seed=6))


@pytest.mark.parametrize(
    ("model", "options"),
    [
        ("lambert+tabulated+diffraction", {"fresnel": "conductor"}),
        ("tabulated+diffraction-free", {"fresnel": "dielectric", "masking": "separable"}),
        ("tabulated+rayleigh-rice", {"fresnel": "conductor", "metal": "Au"}),
        ("lambert+tabulated+diffraction-achromatic", {"fresnel": "none"}),
        ("tabulated", {"ndf_knots": 4}),
    ],
)
def test_direction_scenes_match_the_reference(model, options):
    spec = ModelSpec.parse(model, **options)
    rng = np.random.default_rng(3)
    th = rng.uniform(0.0, 1.5, 300)
    td = rng.uniform(0.0, 1.5, 300)
    pd = rng.uniform(0.0, np.pi, 300)
    theta = _walkers(spec, 2, seed=7)
    plan = compile_plan(spec, DirectionScene(th, td, pd))
    rho = plan.evaluate(theta)
    for w in range(theta.shape[0]):
        p = dict(zip(spec.parameter_names, theta[w], strict=True))
        ref = lobes.evaluate(spec, p, th, td, pd)
        err = np.abs(np.log(rho[w] + 1e-3) - np.log(ref + 1e-3))
        assert err.max() <= 1e-3


def test_tabulated_plans_reject_parameters_outside_their_domain():
    spec = ModelSpec.parse("tabulated")
    plan = compile_plan(spec, DirectionScene([0.1], [0.2], [0.3]))
    theta = _walkers(spec, 0, seed=1)
    theta[0, spec.parameter_names.index("ndf_tau")] = -1.0
    data = plan.gaussian(np.zeros((1, 3)), np.zeros((1, 3)), np.ones((1, 3), dtype=bool))
    assert data.loglike(theta, 0.1)[0] == -np.inf
