"""Benchmark figures: one front per knob with its settings, the likelihood's bars."""

import numpy as np
import pytest
from matplotlib.figure import Figure

from bayesbrdf.plots import plot_accuracy_fronts, plot_likelihood_bench


def panels(fig):
    return [ax for ax in fig.axes if ax.get_label() != "<colorbar>" and ax.get_visible()]


def front_rows():
    rows = []
    knobs = (("phi_mode", ["K=1", "K=4", "tabulated"], 1.0), ("data", ["1%", "5%"], 3.0))
    for knob, values, base in knobs:
        for i, v in enumerate(values):
            rows.append({
                "knob": knob, "value": v, "wall_s": str(base * 10 ** i),
                "pred_error": str(0.1 / (i + 1)), "post_error": str(3.0 - i),
                "covered": str(0.5 + 0.2 * i),
            })  # fmt: skip
    rows.append({"knob": "data", "value": "2%", "wall_s": "50", "pred_error": "0.5",
                 "post_error": "nan", "covered": ""})  # fmt: skip
    return rows


def test_accuracy_fronts_one_front_per_knob():
    fig = plot_accuracy_fronts(front_rows(), defaults={"phi_mode": "tabulated"})
    axes = panels(fig)
    assert len(axes) == 3
    for ax in axes:
        assert ax.get_xscale() == "log"
        assert ax.get_xlabel() == "wall time (s, log scale)"
        assert [ln.get_label() for ln in ax.get_lines()] == ["phi_mode", "data"]
    assert axes[0].get_yscale() == "log" and axes[2].get_yscale() == "linear"
    assert axes[2].get_ylabel().startswith("share of parameters")
    pred = axes[0].get_lines()
    np.testing.assert_allclose(pred[0].get_xdata(), [1.0, 10.0, 100.0])
    np.testing.assert_allclose(pred[0].get_ydata(), [0.1, 0.05, 0.1 / 3])
    # the 2% row has a prediction error (dominated: slower and worse) but no posterior figures
    np.testing.assert_allclose(pred[1].get_xdata(), [3.0, 30.0, 50.0])
    assert len(axes[1].get_lines()[1].get_xdata()) == 2
    texts = {t.get_text() for t in axes[0].texts}
    assert {"K=1", "K=4", "tabulated", "1%", "5%", "2%"} <= texts
    # filled (Pareto) and hollow (dominated) markers: the 2% point is the only dominated one
    hollow = [
        c for c in axes[0].collections if len(c.get_offsets()) and not len(c.get_facecolors())
    ]
    rings = [c for c in hollow if c.get_sizes()[0] > 100]
    assert len(rings) == 1 and tuple(rings[0].get_offsets()[0]) == (100.0, pytest.approx(0.1 / 3))
    dominated = [c for c in hollow if c.get_sizes()[0] < 100 and len(c.get_offsets())]
    assert [tuple(c.get_offsets()[0]) for c in dominated] == [(50.0, 0.5)]


def test_accuracy_fronts_bad_rows_and_target():
    with pytest.raises(ValueError, match="no rows"):
        plot_accuracy_fronts([])
    with pytest.raises(ValueError, match="wall_s"):
        plot_accuracy_fronts([{"knob": "a", "value": "1"}])
    target = Figure()
    assert plot_accuracy_fronts(front_rows(), fig=target) is target


RESULT = {
    "ns_per_point": 5.0, "ns_per_point_default": 2.0, "ns_per_point_numpy": 60.0,
    "workload": {"model": "lambert+ggx+diffraction", "walkers": 32, "K": 4},
    "machine": {"threads": 2, "load_average": 1.0},
}  # fmt: skip


def test_likelihood_bench_bars():
    fig = plot_likelihood_bench(RESULT)
    (ax,) = panels(fig)
    assert [p.get_width() for p in ax.patches] == [2.0, 5.0, 60.0]
    assert ax.get_xscale() == "log" and ax.get_xlabel().startswith("ns per point")
    assert [t.get_text() for t in ax.get_yticklabels()][0].startswith("default")
    assert "32 walkers" in ax.get_title() and "2 threads" in ax.get_title()


def test_likelihood_bench_into_given_axes():
    fig = Figure()
    left, right = fig.subplots(1, 2)
    assert plot_likelihood_bench(RESULT, ax=right) is fig
    assert not left.patches and len(right.patches) == 3
