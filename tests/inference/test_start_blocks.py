"""Block restarts of ``find_map``: an optimum that lacks one block's feature is escaped."""

import numpy as np
import pytest

from bayesbrdf.inference.start import find_map

#: Three blocks of two parameters; each block has a broad local mode at (-2, -2) and a
#: narrow global one at (3, 3), 40 log units higher (a channel with and without its lobe).
N_BLOCKS, WIDE, NARROW, HEIGHT = 3, 1.5, 0.3, 40.0
BOUNDS = np.tile([-6.0, 6.0], (2 * N_BLOCKS, 1))
BLOCKS = [np.array([2 * b, 2 * b + 1]) for b in range(N_BLOCKS)]


def log_post(z):
    u = np.atleast_2d(z).reshape(-1, N_BLOCKS, 2)
    local = -0.5 * np.sum((u + 2.0) ** 2, axis=2) / WIDE**2
    peak = HEIGHT - 0.5 * np.sum((u - 3.0) ** 2, axis=2) / NARROW**2
    return np.logaddexp(local, peak).sum(axis=1)


@pytest.fixture
def candidates():
    return np.random.default_rng(3).uniform(-6.0, 6.0, (300, 2 * N_BLOCKS))


def _at_peak(z):
    """Which blocks sit at the global mode."""
    return np.all(np.abs(z.reshape(N_BLOCKS, 2) - 3.0) < 0.05, axis=1)


def test_block_restarts_reach_the_mode_that_plain_restarts_miss(candidates):
    plain = find_map(log_post, candidates, bounds=BOUNDS, n_starts=2)
    assert not _at_peak(plain.z).all()  # the trap: some block is at its local mode
    best = find_map(log_post, candidates, bounds=BOUNDS, n_starts=2, blocks=BLOCKS)
    assert _at_peak(best.z).all()
    assert best.n_block_moves == np.count_nonzero(~_at_peak(plain.z))
    assert best.log_post == pytest.approx(N_BLOCKS * HEIGHT, abs=1e-6)
    assert best.log_post > plain.log_post + HEIGHT - 1.0


def test_block_restarts_leave_a_found_mode_alone(candidates):
    """At the mode no move gains more than P: the result is the plain one, bit for bit."""
    at_mode = np.vstack([np.full(2 * N_BLOCKS, 3.0 + 1e-3), candidates])
    plain = find_map(log_post, at_mode, bounds=BOUNDS, n_starts=2)
    best = find_map(log_post, at_mode, bounds=BOUNDS, n_starts=2, blocks=BLOCKS)
    assert best.n_block_moves == 0
    np.testing.assert_array_equal(best.z, plain.z)
    assert best.log_post == plain.log_post


class _Stop(Exception):
    pass


@pytest.mark.parametrize(
    ("model", "starts", "blocks"),
    [
        ("lambert+ggx+diffraction", 3, []),
        (
            "lambert+ggx+diffraction-free",
            7,
            [
                [f"{p}_{c}" for p in ("kd", "F0", "psd_A", "psd_b", "psd_c")]
                for c in ("R", "G", "B")
            ],
        ),
    ],
)
def test_fit_gives_per_channel_lobes_more_starts_and_channel_blocks(
    model, starts, blocks, monkeypatch
):
    """The MAP search fit_table asks for (find_map stopped before it runs)."""
    import bayesbrdf.inference.start as start
    from bayesbrdf.evaluation.plan import ReducedScene, compile_plan
    from bayesbrdf.fitting import FitOptions, fit_table
    from bayesbrdf.io.sources import open_source
    from bayesbrdf.physics.model import ModelSpec
    from bayesbrdf.reduction import reduce_table

    seen = {}

    def spy(log_post, candidates, *, bounds, n_starts, required=0, blocks=(), interval=None):
        seen.update(n_starts=n_starts, blocks=[list(b) for b in blocks], required=required)
        seen["interval"] = interval
        seen["first"] = candidates[0]
        raise _Stop

    monkeypatch.setattr(start, "find_map", spy)
    table = open_source("synthetic:wavelength-inconsistent")
    spec = ModelSpec.parse(model)
    with pytest.raises(_Stop):
        fit_table(table, spec, FitOptions(n_candidates=20, n_map_starts=3, n_map_starts_free=7))
    assert seen["n_starts"] == starts
    reduced = reduce_table(table)  # the sampled names, in the sampler's order
    names = compile_plan(spec, ReducedScene(reduced), eps=reduced.eps).parameter_names
    assert [sorted(names[i] for i in b) for b in seen["blocks"]] == [sorted(b) for b in blocks]
    # one more start, required: the derivative test's specular fit (alpha in its logit coordinate)
    from bayesbrdf.dettest import compute_dettest
    from bayesbrdf.inference.priors import default_priors

    assert seen["required"] == 1
    alpha = compute_dettest(reduced).reference.alpha
    z_alpha = default_priors(["alpha"])["alpha"].to_sampler(alpha)
    assert seen["first"][names.index("alpha")] == pytest.approx(z_alpha, rel=1e-9)
    # the search moves every bounded parameter in its interval, sigma0 in log sigma0
    assert list(seen["interval"]) == [n != "sigma0" for n in (*names, "sigma0")]


def test_channel_blocks_leave_out_wavelength_ratios_and_empty_channels():
    from bayesbrdf.fitting import _channel_blocks

    names = ("kd_R", "kd_G", "alpha", "psd_b_R", "lambda_R_over_G", "psd_b_G", "sigma0")
    assert [[names[i] for i in b] for b in _channel_blocks(names)] == [
        ["kd_R", "psd_b_R"],
        ["kd_G", "psd_b_G"],
    ]


def test_a_required_candidate_is_started_whatever_its_value(candidates):
    """The best candidates all lie in the broad basins; a poor point near the narrow mode,
    required, is started and wins (a start the data suggest, far down among prior draws)."""
    near = np.full((1, 2 * N_BLOCKS), 1.5)  # on the narrow modes' slopes
    pool = np.vstack([near, candidates])
    assert log_post(near)[0] < np.sort(log_post(candidates))[-2]  # not among the 2 best
    plain = find_map(log_post, pool, bounds=BOUNDS, n_starts=2)
    assert not _at_peak(plain.z).all()
    best = find_map(log_post, pool, bounds=BOUNDS, n_starts=2, required=1)
    assert _at_peak(best.z).all() and len(best.optima) == 3  # the required start and the 2 best
    assert best.log_post == pytest.approx(N_BLOCKS * HEIGHT, abs=1e-6)
