"""Figure 2(a): per source, the cells against f and against x, the lobe and the floor."""

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from bayesbrdf.physics.model import DEFAULT_WAVELENGTHS
from bayesbrdf.plots import plot_wavelength
from bayesbrdf.wavelength import FigureData

LAM = np.array(DEFAULT_WAVELENGTHS)


def figure_data(name="test", n=300, floor=0.01):
    rng = np.random.default_rng(12)
    f_grid = np.geomspace(0.1, 4.0, 50)
    lobe = 5.0 / (1.0 + 4.0 * f_grid**2) ** 1.75
    xs = [rng.uniform(0.1, 1.5, n) for _ in range(3)]
    return FigureData(
        name=name, verdict="consistent", x=xs, f=[xs[c] / LAM[c] for c in range(3)],
        rho=[5.0 / (1.0 + 4.0 * (xs[c] / LAM[c]) ** 2) ** 1.75 + floor for c in range(3)],
        wavelengths=LAM, f_grid=f_grid, lobe_mean=np.tile(lobe, (3, 1)),
        lobe_low=np.tile(0.9 * lobe, (3, 1)), lobe_high=np.tile(1.1 * lobe, (3, 1)),
        floor=np.full(3, floor), n_cells=n,
    )  # fmt: skip


def test_two_panels_per_source_with_the_cells_against_f_and_x():
    data = [figure_data("a"), figure_data("b")]
    fig = plot_wavelength(data)
    axes = fig.get_axes()
    assert len(axes) == 4
    assert all(ax.get_xscale() == "log" and ax.get_yscale() == "log" for ax in axes)
    assert "f = " in axes[0].get_xlabel() and "x = " in axes[1].get_xlabel()
    assert axes[0].get_title().startswith("a: against f (verdict consistent; 300 cells)")
    assert axes[2].get_title().startswith("b: against f")
    ax_f, ax_x = axes[:2]
    for c in range(3):  # one scatter per channel and panel, its points the cells
        np.testing.assert_allclose(ax_f.collections[2 * c].get_offsets()[:, 0], data[0].f[c])
        np.testing.assert_allclose(ax_x.collections[c].get_offsets()[:, 0], data[0].x[c])
    labels = [t.get_text() for t in ax_f.get_legend().get_texts()]
    assert labels[0].startswith("R (λ = ") and "Lambert floor kd/π" in labels
    assert ax_f.get_xlim() == pytest.approx((0.1, 4.0))


def test_into_a_given_figure_and_no_floor():
    target = Figure()
    assert plot_wavelength(figure_data(floor=float("nan")), fig=target) is target
    labels = [t.get_text() for t in target.axes[0].get_legend().get_texts()]
    assert "Lambert floor kd/π" not in labels


def test_tick_labels_of_a_short_span_do_not_overlap():
    """Around a decade, matplotlib labels minor ticks (2×10⁻¹, 3×10⁻¹…): they collided."""
    xs = [np.geomspace(0.15, 2.0, 40) for _ in range(3)]
    f_grid = np.geomspace(0.15 / LAM[0], 2.0 / LAM[2], 30)
    lobe = 1.0 / (1.0 + f_grid**2)
    data = FigureData(
        name="short", verdict="inconclusive", x=xs, f=[xs[c] / LAM[c] for c in range(3)],
        rho=[1.0 / (1.0 + (xs[c] / LAM[c]) ** 2) for c in range(3)], wavelengths=LAM,
        f_grid=f_grid, lobe_mean=np.tile(lobe, (3, 1)), lobe_low=np.tile(0.9 * lobe, (3, 1)),
        lobe_high=np.tile(1.1 * lobe, (3, 1)), floor=np.full(3, np.nan), n_cells=40,
    )  # fmt: skip
    fig = plot_wavelength([data])
    renderer = FigureCanvasAgg(fig).get_renderer()
    fig.draw(renderer)
    for ax in fig.get_axes():
        lo, hi = ax.get_xlim()
        boxes = sorted(
            (t.get_window_extent(renderer) for t in ax.get_xticklabels(minor=False)
             + ax.get_xticklabels(minor=True)
             if t.get_text() and lo <= t.get_position()[0] <= hi),
            key=lambda b: b.x0,
        )  # fmt: skip
        assert len(boxes) >= 2, ax.get_xlabel()
        for a, b in zip(boxes, boxes[1:], strict=False):
            assert a.x1 <= b.x0, (ax.get_xlabel(), a, b)
