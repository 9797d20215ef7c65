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


# ---- the residual map -----------------------------------------------------------------------


def residual_map_data():
    from types import SimpleNamespace

    from bayesbrdf.residuals import ResidualMap, region_masks, residual_summary

    th = 0.5 * np.pi * (np.arange(90) / 90.0) ** 2
    td = np.radians(np.arange(90) + 0.5)
    x = 2.0 * np.sin(th)[:, None] * np.cos(td)[None, :]
    det = SimpleNamespace(
        theta_h=th, theta_d=td,
        valid=np.broadcast_to(((x > 0.3) & (x < 0.9))[..., None], (90, 90, 3)).copy(),
        prior=np.full((90, 90, 3), 0.95), delta=np.full((90, 90), 0.9),
    )  # fmt: skip
    regions = region_masks(det)
    z = np.random.default_rng(5).normal(size=(90, 90, 3))
    z[regions["diffraction"]] += 2.0
    z[:, 80:] = np.nan
    observed = np.isfinite(z)
    return ResidualMap(
        name="synthetic", hypothesis="H_lambda", theta_h=th, theta_d=td, z=z, r=0.1 * z,
        regions=regions, summary=residual_summary(z, observed, regions),
    )  # fmt: skip


def test_residual_map_has_a_panel_per_channel_with_the_regions():
    from bayesbrdf.plots.wavelength import plot_residual_map
    from bayesbrdf.residuals import GRAZING_DEG, SPECULAR_PEAK_DEG

    d = residual_map_data()
    fig = plot_residual_map(d)
    assert isinstance(fig, Figure)
    panels = [ax for ax in fig.get_axes() if ax.get_label() != "<colorbar>"]
    assert len(panels) == 3
    for c, ax in enumerate(panels):
        mesh = ax.collections[0]
        values = np.ma.getdata(mesh.get_array()).reshape(90, 90)
        mask = np.ma.getmaskarray(mesh.get_array()).reshape(90, 90)
        obs = np.isfinite(d.z[..., c])
        np.testing.assert_array_equal(mask, ~obs)
        np.testing.assert_allclose(values[obs], d.z[..., c][obs])
        assert mesh.get_clim() == (-4.0, 4.0)
        rms = d.summary["diffraction"]["RGB"[c]]["rms"]
        assert ax.get_title().startswith(f"{'RGB'[c]}: rms z  diffr {rms:.2f}")
        lines = [ln.get_xydata() for ln in ax.get_lines() if len(ln.get_xydata()) == 2]
        assert any(np.allclose(xy[:, 1], SPECULAR_PEAK_DEG) for xy in lines)  # θh line
        assert any(np.allclose(xy[:, 0], GRAZING_DEG) for xy in lines)  # θd line
        assert len(ax.collections) >= 2  # the diffraction cells' contour
    assert "H_lambda" in fig._suptitle.get_text()
    FigureCanvasAgg(fig).draw()  # renders


def test_residual_map_into_a_given_figure():
    from bayesbrdf.plots.wavelength import plot_residual_map

    target = Figure()
    assert plot_residual_map(residual_map_data(), fig=target) is target
