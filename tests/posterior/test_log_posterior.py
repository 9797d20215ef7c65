"""The log posterior: never NaN over the support, the dominance term's kernel against numpy."""

import functools

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bayesbrdf.dettest.derivatives import compute_dettest
from bayesbrdf.evaluation.plan import ReducedScene, compile_plan
from bayesbrdf.inference.priors import default_priors
from bayesbrdf.io.sources import open_source
from bayesbrdf.physics.model import ModelSpec
from bayesbrdf.posterior.log_posterior import DominanceTerm, FitData, LogPosterior
from bayesbrdf.reduction import reduce_table


@functools.cache
def _setup():
    table = open_source("synthetic:metal-diffraction")
    reduced = reduce_table(table)
    det = compute_dettest(reduced)
    spec = ModelSpec.from_dict(table.provenance["truth"])
    scene = ReducedScene(reduced)
    plan = compile_plan(spec, scene, eps=reduced.eps)
    priors = default_priors((*plan.parameter_names, "sigma0"))
    data = FitData.from_scene(reduced, scene)
    dom = DominanceTerm(det, scene, eps=reduced.eps)
    truth = table.provenance["truth"]["parameters"]
    return plan, priors, data, dom, det, scene, truth


def test_dominance_kernel_matches_numpy_and_the_dense_stencil():
    plan, priors, data, dom, det, scene, truth = _setup()
    rng = np.random.default_rng(0)
    x = np.array([[truth[n] for n in plan.parameter_names]] * 5)
    x[:, plan.parameter_names.index("alpha")] *= np.exp(rng.normal(0, 0.3, 5))
    rho = plan.evaluate(x)
    np.testing.assert_allclose(dom(rho), dom.reference(rho), rtol=1e-10)
    # 17 walkers (not a multiple of any vector width), one of them flat: zero gradients, N = 0.
    many = np.concatenate([x, x[:1] * np.exp(rng.normal(0, 0.05, (12, x.shape[1])))])
    rho17 = plan.evaluate(many)
    rho17[0] = 1.0 - dom.eps  # log(ρ + ε) = 0 exactly, so the gradients are exactly 0
    assert np.all(np.log(rho17[0] + dom.eps) == 0.0)
    np.testing.assert_allclose(dom(rho17), dom.reference(rho17), rtol=1e-10)
    # The sparse stencil equals the derivative test's own stencil on the full grid.
    grid = np.zeros((5, 90, 90, 3))
    grid[:, scene.cells[:, 0], scene.cells[:, 1]] = np.log(rho + dom.eps)
    from bayesbrdf.dettest.priors import ratio_prior

    q_dense = ratio_prior(det.stencil(grid), det.N_S, det.sigma, pi_min=det.pi_min)
    np.testing.assert_allclose(dom.model_prior(rho), q_dense[:, dom.valid], rtol=1e-10, atol=1e-15)


def test_dominance_kernel_comes_from_the_disk_cache_in_the_next_process():
    """numba's cache serves the kernel to a second process instead of compiling it again.

    As a closure over numba functions it got a new cache key in every process (19-27 s of
    compilation at load 3 per ``fit``, ``wavelength`` or test process).
    """
    import subprocess
    import sys

    code = (
        "import numpy as np\n"
        "from bayesbrdf.evaluation.dominance_kernel import dominance_sum as f\n"
        "i, v, one = np.array([0, 1], dtype=np.int32), np.array([1.0]), np.ones(1)\n"
        "f(np.zeros((1, 2)), i, i[:1], v, i, i[:1], v, one, one, one, one / 2, one, one, 1e-3)\n"
        "print(sum(f.stats.cache_hits.values()), sum(f.stats.cache_misses.values()))\n"
    )
    runs = [
        subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
        for _ in range(2)
    ]
    hits, misses = map(int, runs[1].stdout.split())
    assert (hits, misses) == (1, 0), [r.stdout for r in runs]


def test_dominance_term_prefers_the_truth_shape():
    """At the truth the model's N matches the data's, so agreement beats a lobe-free model."""
    plan, priors, data, dom, *_, truth = _setup()
    x = np.array([[truth[n] for n in plan.parameter_names]] * 2)
    x[1, plan.parameter_names.index("psd_A")] = 1e-6
    t = dom(plan.evaluate(x))
    assert t[0] > t[1]


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_log_posterior_is_never_nan(draw):
    plan, priors, data, dom, *_ = _setup()
    post = LogPosterior(plan, priors, data, dominance=dom)
    bounds = priors.sampler_bounds()
    lo = np.where(np.isfinite(bounds[:, 0]), bounds[:, 0], -30.0)
    hi = np.where(np.isfinite(bounds[:, 1]), bounds[:, 1], 30.0)
    # Points anywhere in the box, on its edges and just outside it.
    u = np.array(draw.draw(st.lists(st.floats(-0.05, 1.05), min_size=lo.size, max_size=lo.size)))
    z = (lo + u * (hi - lo))[None]
    v = post(z)
    assert not np.isnan(v).any()
    assert np.isfinite(v).all() or (v == -np.inf).all()


@pytest.mark.parametrize("likelihood", ["normal", "student-t"])
def test_log_posterior_is_prior_plus_likelihood_plus_beta_times_the_numpy_dominance(likelihood):
    plan, priors, data, dom, *_, truth = _setup()
    post = LogPosterior(plan, priors, data, likelihood=likelihood, dominance=dom, beta=0.7)
    no_dom = LogPosterior(plan, priors, data, likelihood=likelihood)
    x = np.array([[truth[n] for n in plan.parameter_names] + [0.05]] * 3)
    x[:, plan.parameter_names.index("alpha")] *= [1.0, 1.2, 0.8]
    z = priors.to_unconstrained(x)
    want = no_dom(z) + 0.7 * dom.reference(plan.evaluate(x[:, :-1]))
    np.testing.assert_allclose(post(z), want, rtol=1e-10)


def test_alpha_at_its_lower_bound_is_finite():
    plan, priors, data, dom, *_, truth = _setup()
    post = LogPosterior(plan, priors, data, dominance=dom)
    x = np.array([[truth[n] for n in plan.parameter_names] + [0.05]])
    x[0, plan.parameter_names.index("alpha")] = 1.0001e-4
    v = post(priors.to_unconstrained(x))
    assert np.isfinite(v).all()


def test_mixture_needs_both_lobes():
    from bayesbrdf.core.errors import BadInput

    plan, priors, data, *_ = _setup()
    spec = plan.spec.without("diffraction")
    scene = _setup()[5]
    small = compile_plan(spec, scene)
    with pytest.raises(BadInput, match="mixture"):
        LogPosterior(
            small,
            default_priors((*small.parameter_names, "sigma0")),
            data,
            likelihood="mixture",
            mixture_prior=np.full(data.y.shape, 0.5),
        )
