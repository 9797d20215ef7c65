"""The derivative test's figures show its arrays: maps, π that fit uses, settings, titles."""

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import QuadMesh
from matplotlib.figure import Figure
from matplotlib.patches import StepPatch

from bayesbrdf.plots import plot_dettest, plot_dettest_prior, plot_prior_curves
from bayesbrdf.plots.dettest import DETTEST_LAYOUT


def panels(fig):
    return [ax for ax in fig.axes if ax.get_label() != "<colorbar>" and ax.get_visible()]


def mesh_of(ax):
    (mesh,) = [c for c in ax.collections if isinstance(c, QuadMesh)]
    return mesh.get_array()


def test_one_block_of_eight_maps_per_source(dettest_pair):
    fig = plot_dettest(dettest_pair)
    assert isinstance(fig, Figure)
    assert len(fig.subfigs) == 2
    for block, res in zip(fig.subfigs, dettest_pair, strict=True):
        assert block.get_suptitle().startswith(f"{res.name} — derivative test")
        assert f"threshold {res.threshold:g}" in block.get_suptitle()
        axes = panels(block)
        assert len(axes) == 8
        for ax in axes:
            assert ax.get_xlabel() == "θd (degrees)"
            assert ax.get_ylabel().startswith("θh (degrees")
            assert ax.get_xlim() == (0.0, 90.0) and ax.get_ylim() == (0.0, 90.0)
        titles = [ax.get_title() for ax in axes]
        assert titles[0].startswith("BRDF")
        assert [t.split(",")[1].split()[0] for t in titles[1:4]] == ["R", "G", "B"]
        assert titles[4].startswith("discriminability Δ")
        for t, ch in zip(titles[5:], "RGB", strict=True):
            assert t.startswith(f"π, {ch}: prior fit uses")
    assert [k for row in DETTEST_LAYOUT for k in row][5:] == ["pi_R", "pi_G", "pi_B"]


def test_map_images_are_the_dettest_arrays(dettest_pair):
    res = dettest_pair[0]
    axes = panels(plot_dettest(res).subfigs[0])
    brdf = mesh_of(axes[0])
    ok = res.measured[..., 1]
    np.testing.assert_allclose(brdf[ok], res.log_rho[..., 1][ok] / np.log(10.0))
    np.testing.assert_array_equal(np.ma.getmaskarray(brdf), ~ok)
    for c in range(3):
        valid = res.valid[..., c]
        n_map, pi_map = mesh_of(axes[1 + c]), mesh_of(axes[5 + c])
        assert n_map.shape == pi_map.shape == (90, 90)
        np.testing.assert_array_equal(np.ma.getmaskarray(pi_map), ~valid)
        np.testing.assert_allclose(n_map[valid], res.N[..., c][valid])
        np.testing.assert_allclose(pi_map[valid], res.prior[..., c][valid])
        assert mesh_of(axes[5 + c]).count() == valid.sum()
    assert not res.valid[..., 2].any()  # the fixture's empty blue channel: all grey
    assert mesh_of(axes[7]).count() == 0 and "no cell" in axes[3].get_title()
    np.testing.assert_allclose(mesh_of(axes[4]).compressed(), res.delta[res.valid.any(-1)])


def test_no_title_is_clipped(dettest_pair):
    """The first title used to run off its panel; now every title fits inside its figure."""
    long = "nbrdf:a-material-with-a-rather-long-name"
    fig = plot_dettest(dettest_pair[0], names=[long])
    renderer = FigureCanvasAgg(fig).get_renderer()
    fig.draw(renderer)
    width, height = fig.bbox.width, fig.bbox.height
    texts = [ax.title for ax in panels(fig)] + [fig.subfigs[0]._suptitle]
    for t in texts:
        box = t.get_window_extent(renderer)
        assert 0 <= box.x0 and box.x1 <= width and box.y1 <= height, t.get_text()
    boxes = sorted((ax.title.get_window_extent(renderer) for ax in panels(fig)[:4]),
                   key=lambda b: b.x0)  # fmt: skip
    for a, b in zip(boxes, boxes[1:], strict=False):
        assert a.x1 <= b.x0  # neighbouring titles do not overlap


def test_names_and_target_figure(dettest_pair):
    target = Figure()
    assert plot_dettest(dettest_pair, names=["a", "b"], fig=target) is target
    assert [s.get_suptitle().split(" — ")[0] for s in target.subfigs] == ["a", "b"]
    with pytest.raises(ValueError, match="1 names for 2 results"):
        plot_dettest(dettest_pair, names=["only one"])


def test_prior_panels(dettest_noisy):
    res = dettest_noisy
    fig = plot_dettest_prior([res, res], names=["a", "b"])
    axes = panels(fig)
    assert len(axes) == 2 * 4
    assert axes[0].get_title().startswith("a: discriminability")
    assert axes[4].get_title().startswith("b: discriminability")
    for ax in axes[:3]:
        assert ax.get_xlabel() == "θd (degrees)"
    assert "noise of N, G" in axes[1].get_title() and "prior π, G" in axes[2].get_title()
    hist = axes[3]
    assert hist.get_xlabel() == "π" and hist.get_ylabel() == "valid cells"
    counts = [p.get_data().values.sum() for p in hist.patches if isinstance(p, StepPatch)]
    assert sum(counts) == res.valid[..., 1].sum()
    valid = res.valid[..., 1]
    np.testing.assert_allclose(mesh_of(axes[2])[valid], res.prior[..., 1][valid])
    assert "prior π, R" in panels(plot_dettest_prior(res, channel="R"))[2].get_title()
    with pytest.raises(ValueError):
        plot_dettest_prior(res, channel="X")


def test_prior_curves_cross_one_half_at_half_n_s():
    target = Figure()
    fig = plot_prior_curves((0.1, 0.3), sigma=(0.02, 0.05), fig=target)
    assert fig is target
    axes = panels(fig)
    assert len(axes) == 2
    for ax, s in zip(axes, (0.02, 0.05), strict=True):
        assert ax.get_xlabel() == "N" and ax.get_ylabel() == "π"
        assert f"σ = {s:g}" in ax.get_title()
        curves = [ln for ln in ax.get_lines() if ln.get_label().startswith("N_S = ")]
        assert [ln.get_label() for ln in curves] == ["N_S = 0.1", "N_S = 0.3"]
        for ln, n_s in zip(curves, (0.1, 0.3), strict=True):
            x, y = ln.get_xdata(), ln.get_ydata()
            assert np.interp(0.5 * n_s, x, y) == pytest.approx(0.5, abs=1e-3)
            assert y[0] > 0.99 and y[-1] < 0.01
    with pytest.raises(ValueError):
        plot_prior_curves(())
