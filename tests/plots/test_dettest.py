"""Smoke tests of the figures: panel count, axis labels, titles, files."""

import numpy as np
import pytest

from bayesbrdf.core.table import BRDFTable
from bayesbrdf.dettest.derivatives import run_dettest
from bayesbrdf.physics.geometry import bin_angles, both_above_horizon
from bayesbrdf.plots.dettest import plot_dettest
from bayesbrdf.reduction import reduce_table


@pytest.fixture(scope="module")
def results():
    th, td, pd = bin_angles()
    th3, td3 = th[:, None, None], td[None, :, None]
    above = both_above_horizon(th3, td3, pd[None, None, :])
    x = 2.0 * np.sin(th3) * np.cos(td3)
    rho = 0.05 + np.exp(-(np.tan(th3) ** 2) / 0.02) + 0.5 * (1.0 + (3.0 * x) ** 2) ** -1.5
    rho = np.broadcast_to(rho[..., None], (90, 90, 180, 3))
    mask = np.broadcast_to(above[..., None], rho.shape).copy()
    mask[..., 2] = False  # an empty channel must still draw (all grey)
    red = reduce_table(BRDFTable(values=np.where(mask, rho, 0.0), mask=mask))
    return [run_dettest(red, name="first"), run_dettest(red, name="second")]


def panels(fig):
    return [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]


def test_one_row_per_source_with_five_panels(results, tmp_path):
    path = tmp_path / "sheet.png"
    fig = plot_dettest(results, path=path)
    axes = panels(fig)
    assert len(axes) == 2 * 5
    for ax in axes:
        assert ax.get_xlabel() == "θd (degrees)"
        assert ax.get_ylabel().startswith("θh (degrees")
        assert ax.get_xlim() == (0.0, 90.0) and ax.get_ylim() == (0.0, 90.0)
    titles = [ax.get_title() for ax in axes]
    assert titles[0].startswith("first") and titles[5].startswith("second")
    assert [t.split(",")[1].split()[0] for t in titles[1:4]] == ["R", "G", "B"]
    assert "Δ" in titles[4]
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sheet.png"]


def test_single_result_and_names(results):
    fig = plot_dettest(results[0], names=["custom"])
    assert len(panels(fig)) == 5
    assert panels(fig)[0].get_title().startswith("custom")
    with pytest.raises(ValueError):
        plot_dettest(results, names=["only one"])


def test_importing_the_test_and_the_plots_stays_light():
    import subprocess
    import sys

    code = (
        "import sys, bayesbrdf.dettest.derivatives, bayesbrdf.plots.dettest, bayesbrdf.cli.dettest; "
        "heavy = {'matplotlib', 'emcee', 'arviz', 'arviz_base', 'colour', 'numba', 'dask'}; "
        "print(sorted({m.split('.')[0] for m in sys.modules} & heavy))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
