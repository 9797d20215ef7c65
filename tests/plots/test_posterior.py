"""Figures of runs, predictive checks, renderings and benchmarks: what each panel shows."""

import json

import numpy as np
import pytest
from matplotlib.collections import QuadMesh
from matplotlib.colors import to_rgba
from matplotlib.image import AxesImage
from matplotlib.patches import StepPatch

from bayesbrdf.core.table import BRDFTable
from bayesbrdf.dettest.derivatives import run_dettest
from bayesbrdf.evaluation.render import Rendering
from bayesbrdf.physics.geometry import bin_angles, both_above_horizon
from bayesbrdf.plots import dettest as plots
from bayesbrdf.prediction import Predictive
from bayesbrdf.reduction import reduce_table

NAMES = ("alpha", "psd_b", "F0_R", "sigma0")
TRUTH = {"alpha": 0.08, "psd_b": 2.0, "F0_R": 0.9}


def fake_run(*, n_ens=2, walkers=5, draws=60, truth=True, seed=0):
    """A run DataTree with the layout of bayesbrdf.inference.results (posterior + attrs)."""
    import xarray as xr

    rng = np.random.default_rng(seed)
    n_chain = n_ens * walkers
    ens = np.repeat(np.arange(n_ens), walkers)
    centre = {"alpha": 0.08, "psd_b": 2.0, "F0_R": 0.9, "sigma0": 0.01}
    scale = {"alpha": 1e-3, "psd_b": 0.05, "F0_R": 0.01, "sigma0": 1e-3}
    post = xr.Dataset(
        {
            n: (("chain", "draw"), centre[n] + scale[n] * rng.standard_normal((n_chain, draws)))
            for n in NAMES
        },
        coords={"chain": np.arange(n_chain), "draw": np.arange(draws), "ensemble": ("chain", ens)},
    )
    attrs = {"source": "synthetic:test", "json_attrs": json.dumps(["truth"] if truth else [])}
    if truth:
        attrs["truth"] = json.dumps({"parameters": TRUTH})
    return xr.DataTree.from_dict({"/": xr.Dataset(attrs=attrs), "posterior": post})


def panels(fig):
    return [ax for ax in fig.axes if ax.get_label() != "<colorbar>" and ax.get_visible()]


def is_png(path) -> bool:
    return path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_parameter_labels_carry_units():
    assert plots.parameter_label("psd_b") == "psd_b (µm)"
    assert plots.parameter_label("psd_A_G") == "psd_A_G (1/sr)"
    assert plots.parameter_label("kd_R") == "kd_R (1)"
    assert plots.parameter_label("sigma_rms") == "sigma_rms (µm)"
    assert plots.parameter_label("mystery") == "mystery"


def test_trace_rows_per_parameter_coloured_by_ensemble(tmp_path):
    run = fake_run(n_ens=3, walkers=4)
    path = tmp_path / "trace.png"
    fig = plots.plot_trace(run, path=path)
    axes = panels(fig)
    assert len(axes) == 2 * len(NAMES)
    traces, ranks = axes[0::2], axes[1::2]
    for ax, name in zip(traces, NAMES, strict=True):
        assert ax.get_ylabel() == plots.parameter_label(name)
        assert ax.get_xlabel().startswith("kept draw")
        assert ax.get_title().startswith(f"{name}: nested R̂")
        lines = ax.get_lines()
        assert len(lines) == 12  # one per walker
        colours = [to_rgba(ln.get_color()) for ln in lines]
        # walkers 0-3, 4-7, 8-11 belong to ensembles 0, 1, 2: one colour each
        assert len({colours[i] for i in range(4)}) == 1
        assert len({colours[0], colours[4], colours[8]}) == 3
        np.testing.assert_array_equal(lines[5].get_ydata(), run["posterior"][name].values[5])
    for ax in ranks:
        steps = [p for p in ax.patches if isinstance(p, StepPatch)]
        assert len(steps) == 3  # one rank histogram per ensemble
        # counts relative to uniform average to one over each ensemble's draws
        for s in steps:
            assert np.mean(s.get_data().values) == pytest.approx(1.0, rel=1e-9)
        assert ax.get_xlabel() == "rank among all draws"
    legend_texts = [t.get_text() for t in fig.legends[0].get_texts()]
    assert legend_texts == ["ensemble 0", "ensemble 1", "ensemble 2"]
    assert is_png(path)
    assert [p.name for p in tmp_path.iterdir()] == ["trace.png"]


def test_trace_subset_and_unknown_name():
    fig = plots.plot_trace(fake_run(), var_names=["alpha"])
    assert len(panels(fig)) == 2
    with pytest.raises(ValueError, match="nope"):
        plots.plot_trace(fake_run(), var_names=["nope"])


def truth_lines(ax):
    return [ln for ln in ax.get_lines() if to_rgba(ln.get_color()) == to_rgba("C3")]


def test_marginals_show_hdi_mean_and_truth():
    run = fake_run()
    fig = plots.plot_marginals(run, ncols=3)
    axes = panels(fig)
    assert len(axes) == len(NAMES)  # the sixth slot of the 2 x 3 grid is hidden
    for ax, name in zip(axes, NAMES, strict=True):
        assert ax.get_xlabel() == plots.parameter_label(name)
        assert ax.get_ylabel() == "posterior density"
        lines = truth_lines(ax)
        if name in TRUTH:
            assert len(lines) == 1 and lines[0].get_xdata()[0] == TRUTH[name]
            assert "truth" in ax.get_title()
        else:  # sigma0 has no true value
            assert not lines
        x = run["posterior"][name].values.reshape(-1)
        mean_line = [ln for ln in ax.get_lines() if ln.get_linestyle() == "--"]
        assert mean_line[0].get_xdata()[0] == pytest.approx(x.mean())
        (span,) = [p for p in ax.patches if p.get_label() == "94 % HDI"]
        lo, hi = span.get_x(), span.get_x() + span.get_width()
        assert lo < x.mean() < hi
        assert 0.9 < np.mean((x >= lo) & (x <= hi)) < 0.97


def test_marginals_without_truth():
    fig = plots.plot_marginals(fake_run(), truths={})
    assert not any(truth_lines(ax) for ax in panels(fig))
    fig = plots.plot_marginals(fake_run(truth=False))
    assert not any(truth_lines(ax) for ax in panels(fig))


def test_corner_grid_labels_and_truths(tmp_path):
    run = fake_run()
    fig = plots.plot_corner(run, path=tmp_path / "corner.png")
    names = [n for n in NAMES if n != "sigma0"]
    k = len(names)
    assert len(fig.axes) == k * k
    grid = np.array(fig.axes).reshape(k, k)
    assert [grid[-1, j].get_xlabel() for j in range(k)] == [plots.parameter_label(n) for n in names]
    assert [grid[i, 0].get_ylabel() for i in range(1, k)] == [
        plots.parameter_label(n) for n in names[1:]
    ]
    for j, n in enumerate(names):  # the truth is a vertical line on each diagonal panel
        xs = [ln.get_xdata()[0] for ln in grid[j, j].get_lines() if len(ln.get_xdata())]
        assert any(x == pytest.approx(TRUTH[n]) for x in xs)
    assert "truth" in fig.get_suptitle()
    assert is_png(tmp_path / "corner.png")


def fake_predictive():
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


def test_ppc_maps_per_channel(tmp_path):
    pred = fake_predictive()
    fig = plots.plot_ppc(pred, path=tmp_path / "ppc.png")
    axes = panels(fig)
    assert len(axes) == 9
    for i, ax in enumerate(axes):
        ch = "RGB"[i // 3]
        assert ax.get_title().startswith(f"{ch}: ")
        assert ax.get_xlabel() == "θd (degrees)" and ax.get_ylabel().startswith("θh (degrees")
        (mesh,) = [c for c in ax.collections if isinstance(c, QuadMesh)]
        data = mesh.get_array()
        obs = pred.observed[..., i // 3]
        assert data.shape == (90, 90)
        np.testing.assert_array_equal(np.ma.getmaskarray(data), ~obs)
        expected = (pred.y, pred.m, pred.z)[i % 3][..., i // 3]
        if i % 3 < 2:
            expected = expected / np.log(10.0)
        np.testing.assert_allclose(data[obs], expected[obs])
    assert "observed y" in axes[0].get_title() and "model" in axes[1].get_title()
    assert "standardised residual" in axes[2].get_title()
    labels = {ax.get_ylabel() for ax in fig.axes if ax.get_label() == "<colorbar>"}
    assert "(y − m) / s" in labels
    assert "posterior predictive check" in fig.get_suptitle()


def fake_rendering(with_sd=True):
    rng = np.random.default_rng(0)
    shape = (2, 16, 16, 3)
    lit = np.zeros(shape[:3], dtype=bool)
    lit[:, 4:12, 4:12] = True
    meas = np.where(lit[..., None], rng.random(shape), 0.0)
    return Rendering(
        measured=meas, model=meas * 1.01, sd=meas * 0.01 if with_sd else None, lit=lit,
        measured_valid=lit, lights=((45.0, 0.0), (30.0, 90.0)), exposure=1.0, sd_exposure=50.0,
        model_label="posterior mean", source="synthetic:x", n_draws=8 if with_sd else 0,
    )  # fmt: skip


def test_render_figure_one_image_per_light_and_panel(tmp_path):
    r = fake_rendering()
    fig = plots.plot_render(r, path=tmp_path / "spheres.png")
    axes = panels(fig)
    assert len(axes) == 2 * 3
    imgs = r.images()
    for k, ax in enumerate(axes):
        (im,) = [a for a in ax.get_children() if isinstance(a, AxesImage)]
        np.testing.assert_allclose(im.get_array(), imgs[r.panels[k % 3]][k // 3])
        assert ax.get_xlabel() == "x (sphere radii)"
    assert axes[0].get_ylabel().startswith("light θ = 45°, φ = 0°")
    assert axes[3].get_ylabel().startswith("light θ = 30°, φ = 90°")
    assert [ax.get_title().split()[0] for ax in axes[:3]] == ["measured", "model:", "posterior"]
    assert "×50" in axes[2].get_title()
    assert len(panels(plots.plot_render(fake_rendering(with_sd=False)))) == 2 * 2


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


def test_accuracy_fronts_one_front_per_knob(tmp_path):
    rows = front_rows()
    fig = plots.plot_accuracy_fronts(
        rows, defaults={"phi_mode": "tabulated"}, path=tmp_path / "fronts.png"
    )
    axes = panels(fig)
    assert len(axes) == 3
    for ax in axes:
        assert ax.get_xscale() == "log"
        assert ax.get_xlabel() == "wall time (s, log scale)"
        assert [ln.get_label() for ln in ax.get_lines()] == ["phi_mode", "data"]
    assert axes[0].get_yscale() == "log" and axes[2].get_yscale() == "linear"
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
    assert is_png(tmp_path / "fronts.png")
    with pytest.raises(ValueError, match="no rows"):
        plots.plot_accuracy_fronts([])
    with pytest.raises(ValueError, match="wall_s"):
        plots.plot_accuracy_fronts([{"knob": "a", "value": "1"}])


def test_likelihood_bench_bars():
    result = {
        "ns_per_point": 5.0, "ns_per_point_default": 2.0, "ns_per_point_numpy": 60.0,
        "workload": {"model": "lambert+ggx+diffraction", "walkers": 32, "K": 4},
        "machine": {"threads": 2, "load_average": 1.0},
    }  # fmt: skip
    fig = plots.plot_likelihood_bench(result)
    (ax,) = panels(fig)
    widths = [p.get_width() for p in ax.patches]
    assert widths == [2.0, 5.0, 60.0]
    assert ax.get_xscale() == "log" and ax.get_xlabel().startswith("ns per point")
    assert [t.get_text() for t in ax.get_yticklabels()][0].startswith("default")


@pytest.fixture(scope="module")
def dettest_result():
    th, td, pd = bin_angles()
    th3, td3 = th[:, None, None], td[None, :, None]
    above = both_above_horizon(th3, td3, pd[None, None, :])
    x = 2.0 * np.sin(th3) * np.cos(td3)
    rho = 0.05 + np.exp(-(np.tan(th3) ** 2) / 0.02) + 0.5 * (1.0 + (3.0 * x) ** 2) ** -1.5
    rho = np.broadcast_to(rho[..., None], (90, 90, 180, 3))
    rng = np.random.default_rng(2)
    rho = rho * np.exp(0.01 * rng.standard_normal(rho.shape))
    mask = np.broadcast_to(above[..., None], rho.shape).copy()
    return run_dettest(
        reduce_table(BRDFTable(values=np.where(mask, rho, 0.0), mask=mask)), name="s"
    )


def test_dettest_prior_panels(dettest_result, tmp_path):
    res = dettest_result
    fig = plots.plot_dettest_prior([res, res], names=["a", "b"], path=tmp_path / "prior.png")
    axes = panels(fig)
    assert len(axes) == 2 * 4
    assert axes[0].get_title().startswith("a: discriminability")
    assert axes[4].get_title().startswith("b: discriminability")
    for ax in axes[:3]:
        assert ax.get_xlabel() == "θd (degrees)"
    assert "noise of N, G" in axes[1].get_title() and "prior π, G" in axes[2].get_title()
    hist = axes[3]
    assert hist.get_xlabel() == "π (1)" and hist.get_ylabel() == "valid cells"
    counts = [p.get_data().values.sum() for p in hist.patches if isinstance(p, StepPatch)]
    assert sum(counts) == res.valid[..., 1].sum()
    (mesh,) = [c for c in axes[2].collections if isinstance(c, QuadMesh)]
    np.testing.assert_allclose(
        mesh.get_array()[res.valid[..., 1]], res.prior[..., 1][res.valid[..., 1]]
    )
    fig = plots.plot_dettest_prior(res, channel="R")
    assert "prior π, R" in panels(fig)[2].get_title()
    with pytest.raises(ValueError):
        plots.plot_dettest_prior(res, channel="X")


def test_plot_module_stays_light():
    import subprocess
    import sys

    code = (
        "import sys, bayesbrdf.plots.dettest, bayesbrdf.evaluation.render, bayesbrdf.prediction, "
        "bayesbrdf.cli.render; "
        "heavy = {'matplotlib', 'emcee', 'arviz', 'arviz_base', 'arviz_stats', 'colour', "
        "'numba', 'dask', 'corner', 'xarray'}; "
        "print(sorted({m.split('.')[0] for m in sys.modules} & heavy))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_prior_curves_cross_one_half_at_half_n_s():
    fig = plots.plot_prior_curves((0.1, 0.3), sigma=(0.02, 0.05))
    axes = panels(fig)
    assert len(axes) == 2
    for ax in axes:
        assert ax.get_xlabel() == "N (1)" and ax.get_ylabel() == "π (1)"
        curves = [ln for ln in ax.get_lines() if ln.get_label().startswith("N_S = ")]
        assert [ln.get_label() for ln in curves] == ["N_S = 0.1", "N_S = 0.3"]
        for ln, n_s in zip(curves, (0.1, 0.3), strict=True):
            x, y = ln.get_xdata(), ln.get_ydata()
            assert np.interp(0.5 * n_s, x, y) == pytest.approx(0.5, abs=1e-3)
            assert y[0] > 0.99 and y[-1] < 0.01
    with pytest.raises(ValueError):
        plots.plot_prior_curves(())


def test_trace_draws_at_most_max_walkers_per_ensemble():
    run = fake_run(n_ens=2, walkers=10)
    fig = plots.plot_trace(run, var_names=["alpha"], max_walkers=4)
    trace = panels(fig)[0]
    assert len(trace.get_lines()) == 8
    assert "4 of 10 per ensemble" in fig.legends[0].get_title().get_text()
    steps = [p for p in panels(fig)[1].patches if isinstance(p, StepPatch)]
    assert sum(s.get_data().values.mean() for s in steps) == pytest.approx(2.0)  # all walkers
    assert (
        len(panels(plots.plot_trace(run, var_names=["alpha"], max_walkers=None))[0].get_lines())
        == 20
    )
