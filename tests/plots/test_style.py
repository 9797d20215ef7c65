"""The plots package: light to import, one curated namespace, atomic saving."""

import subprocess
import sys

import pytest
from matplotlib.figure import Figure

import bayesbrdf.plots
from bayesbrdf.plots import plot_prior_curves, plot_trace, save_figure


def is_png(path) -> bool:
    return path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_importing_the_plots_stays_light():
    code = (
        "import sys, bayesbrdf.plots, bayesbrdf.dettest.derivatives, bayesbrdf.cli.dettest, "
        "bayesbrdf.evaluation.render, bayesbrdf.prediction, bayesbrdf.cli.render; "
        "heavy = {'matplotlib', 'emcee', 'arviz', 'arviz_base', 'arviz_stats', 'arviz_plots', "
        "'colour', 'numba', 'dask', 'corner', 'xarray'}; "
        "print(sorted({m.split('.')[0] for m in sys.modules} & heavy))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_the_namespace_is_curated_and_every_plot_takes_no_path():
    import inspect

    names = bayesbrdf.plots.__all__
    assert names == sorted(names) and "save_figure" in names and "by_ensemble" in names
    for name in names:
        obj = getattr(bayesbrdf.plots, name)
        assert obj.__doc__ and "Returns" in obj.__doc__ and "Examples" in obj.__doc__, name
        if name.startswith("plot_"):
            params = inspect.signature(obj).parameters
            assert "path" not in params, name
            assert {"ax", "fig", "plot_collection", "plot_matrix"} & set(params), name
            later = list(params.values())[1:]
            assert all(p.kind in (p.KEYWORD_ONLY, p.VAR_KEYWORD) for p in later), name


def test_save_figure_writes_atomically(tmp_path, make_run):
    fig = plot_prior_curves()
    save_figure(fig, tmp_path / "prior.png", dpi=50)
    assert is_png(tmp_path / "prior.png")
    save_figure(plot_trace(make_run(), var_names=["alpha"]), tmp_path / "trace.png")
    assert is_png(tmp_path / "trace.png")
    save_figure(fig, tmp_path / "prior.pdf")
    assert (tmp_path / "prior.pdf").read_bytes()[:4] == b"%PDF"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["prior.pdf", "prior.png", "trace.png"]
    with pytest.raises(FileNotFoundError):
        save_figure(Figure(), tmp_path / "missing" / "x.png")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["prior.pdf", "prior.png", "trace.png"]
