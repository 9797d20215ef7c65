"""Compiled plans in the ``quadrature:N`` spectral mode against bayesbrdf.physics.lobes.

``quadrature:N`` gives each channel its own N Gauss nodes (physics.spectral.quadrature_rule);
plans see them as the union of the three channels' nodes with a block weight matrix, like a
band table whose weights vanish off-channel. Same pattern and tolerances as test_plan.py.
"""

from dataclasses import replace

import numpy as np
import pytest

from bayesbrdf.evaluation.plan import DirectionScene, compile_plan
from bayesbrdf.physics import lobes
from bayesbrdf.physics.model import ModelSpec
from bayesbrdf.physics.spectral import channel_centroids

RTOL = 1e-9  # as test_plan.py: sin²θh near 0 in physics.ndf
ATOL = 1e-300

# Every diffraction effect, a per-channel lobe, and a fixed metal (spectral Fresnel per node).
VARIANTS = [
    ("lambert+ggx+diffraction", {"spectral": "quadrature:3"}),
    ("lambert+ggx+diffraction", {"spectral": "quadrature:2", "channel_amplitudes": "free"}),
    ("beckmann+diffraction-free", {"spectral": "quadrature:4"}),
    ("lambert+ggx+diffraction-achromatic", {"spectral": "quadrature:3"}),
    ("lambert+ggx+rayleigh-rice", {"fresnel": "dielectric", "spectral": "quadrature:5"}),
    ("ggx+rayleigh-rice", {"fresnel": "conductor", "metal": "Cu", "spectral": "quadrature:3"}),
    ("ggx+diffraction", {"fresnel": "conductor", "metal": "Au", "spectral": "quadrature:6"}),
    ("diffraction", {"spectral": "quadrature:1"}),
]


@pytest.fixture(scope="module")
def directions():
    rng = np.random.default_rng(21)
    n = 300
    th = rng.uniform(0, np.pi / 2, n)
    td = rng.uniform(0, np.pi / 2, n)
    pd = rng.uniform(0, 2 * np.pi, n)
    th[:2], td[:2] = [0.0, 1e-3], [np.radians(89.9), 0.0]
    return th, td, pd


def _params(spec: ModelSpec, n: int, seed: int) -> list[dict]:
    """Values inside the default priors (DESIGN §6), as test_plan.py draws them."""
    rng = np.random.default_rng(seed)
    log_uniform = {"alpha": (1e-3, 1.0), "ks": (0.1, 10.0), "psd_A": (1e-3, 10.0)}
    log_uniform["psd_b"] = (0.1, 20.0)
    ranges = {"kd": (0.0, 1.0), "F0": (0.0, 1.0), "psd_c": (1.05, 6.0), "eta": (1.0, 3.0)}
    out = []
    for _ in range(n):
        p = {}
        for name in spec.parameter_names:
            base = name.rsplit("_", 1)[0] if name[-2:] in ("_R", "_G", "_B") else name
            if base in log_uniform:
                lo, hi = np.log(log_uniform[base])
                p[name] = float(np.exp(rng.uniform(lo, hi)))
            else:
                p[name] = float(rng.uniform(*ranges[base]))
        out.append(p)
    return out


def _theta(spec: ModelSpec, params: list[dict]) -> np.ndarray:
    return np.array([[p[k] for k in spec.parameter_names] for p in params])


@pytest.mark.parametrize(("model", "options"), VARIANTS)
def test_quadrature_plan_matches_the_reference(directions, model, options):
    spec = ModelSpec.parse(model, **options)
    plan = compile_plan(spec, DirectionScene(*directions))
    params = _params(spec, 3, seed=22)
    theta = _theta(spec, params)
    rho = plan.evaluate(theta)
    parts = plan.evaluate_components(theta)
    for w, p in enumerate(params):
        np.testing.assert_allclose(
            rho[w], lobes.evaluate(spec, p, *directions), rtol=RTOL, atol=ATOL
        )
        ref = lobes.evaluate_components(spec, p, *directions)
        assert set(parts) == set(ref)
        for name in ref:
            np.testing.assert_allclose(parts[name][w], ref[name], rtol=RTOL, atol=ATOL)


def test_one_node_per_channel_is_the_effective_mode_at_the_centroids(directions):
    """quadrature:1's node is each channel's centroid: the effective mode at those wavelengths."""
    spec = ModelSpec.parse("lambert+ggx+diffraction-free", spectral="quadrature:1")
    lam = tuple(float(v) for v in channel_centroids("quadrature:1"))
    effective = replace(spec, spectral="effective", wavelengths=lam)
    theta = _theta(spec, _params(spec, 4, seed=23))
    scene = DirectionScene(*directions)
    np.testing.assert_allclose(
        compile_plan(spec, scene).evaluate(theta),
        compile_plan(effective, scene).evaluate(theta),
        rtol=1e-13,
        atol=ATOL,
    )


def test_more_nodes_move_the_plan_towards_the_converged_lobe(directions):
    """|quadrature:N − quadrature:6| in log ρ falls by > 10× per added node (plan path)."""
    scene = DirectionScene(*directions)
    base = ModelSpec.parse("diffraction", fresnel="none")
    theta = np.array([[1.0, 2.0, 2.5], [0.1, 12.0, 5.5]])  # psd_A, psd_b, psd_c
    assert base.parameter_names == ("psd_A", "psd_b", "psd_c")
    ref = compile_plan(replace(base, spectral="quadrature:6"), scene).evaluate(theta)
    up = ref[..., 0] > 0.0
    errors = []
    for n in (1, 2, 3, 4):
        rho = compile_plan(replace(base, spectral=f"quadrature:{n}"), scene).evaluate(theta)
        errors.append(float(np.max(np.abs(np.log(rho[up]) - np.log(ref[up])))))
    assert all(a > 10 * b for a, b in zip(errors[:-1], errors[1:], strict=True)), errors
    assert errors[2] < 1e-4
