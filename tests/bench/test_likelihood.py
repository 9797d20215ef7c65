"""``bayesbrdf bench likelihood``: the standard workload runs and reports what DESIGN §8 asks."""

import json

import numpy as np

from bayesbrdf.bench.likelihood import BENCH_MODEL, BENCH_TRUTH, bench_reduced
from bayesbrdf.cli import main
from bayesbrdf.evaluation.plan import set_num_threads
from bayesbrdf.physics.model import ModelSpec


def test_bench_likelihood_json(capsys):
    try:
        assert main(["bench", "likelihood", "--json", "--repeats", "2", "--threads", "2"]) == 0
    finally:
        set_num_threads(None)
    r = json.loads(capsys.readouterr().out)
    wl = r["workload"]
    assert (wl["model"], wl["walkers"], wl["channels"], wl["K"]) == (BENCH_MODEL, 32, 3, 4)
    assert (wl["fresnel"], wl["spectral"]) == ("schlick", "effective")
    assert wl["n_points"] > 0.95 * 8100  # the reduced grid, nearly every cell
    for key in (
        "ns_per_point",
        "ns_per_point_default",
        "ns_per_point_numpy",
        "cpu_ns_per_point",
        "ns_per_point_tabulated",
    ):
        assert r[key] > 0
    assert wl["tabulated_model"] == "lambert+tabulated+diffraction"
    assert r["tabulated_over_default"] == r["ns_per_point_tabulated"] / r["ns_per_point_default"]
    # The compiled plan and the plain numpy path agree on the same workload.
    assert r["max_abs_diff_vs_numpy"] < 1e-6
    assert r["machine"]["threads"] == 2 and r["repeats"] == 2


def test_bench_data_are_the_model_with_one_percent_noise():
    red = bench_reduced()
    spec = ModelSpec.parse(BENCH_MODEL)
    assert set(BENCH_TRUTH) == set(spec.parameter_names)
    # The mirror-bin noise estimate recovers the 1 % multiplicative noise of log ρ.
    np.testing.assert_allclose(red.noise_level, 0.01, rtol=0.05)


def test_bench_refuses_bad_options(capsys):
    assert main(["bench", "likelihood", "--repeats", "0"]) == 2
    assert main(["bench", "nonsense"]) == 2
    assert "error" in capsys.readouterr().err
