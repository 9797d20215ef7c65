"""The figure of ``bench fits``: one histogram and one median line per model."""

import numpy as np
import pytest
from matplotlib.patches import Polygon

from bayesbrdf.plots.fits import plot_fits


def rows():
    out = []
    values = {
        "ABC (Löw 2012)": [0.2, 0.4, 0.6],
        "SGD (Bagher 2012)": [0.1, 0.9, 1.3],
        "lambert+ggx+diffraction (MAP)": [0.3, 0.5, 0.7],
    }
    for label, vs in values.items():
        for k, v in enumerate(vs):
            published = not label.startswith("lambert")
            out.append({
                "material": f"m{k}", "label": label, "log_rmse": str(v),
                "estimate": "published" if published else "MAP",
                "converged": "" if published else ("1" if k == 0 else "0"),
            })  # fmt: skip
    return out


def test_one_step_histogram_and_median_per_model():
    fig = plot_fits(list(reversed(rows())), bins=10)  # published fits first, in row order
    (ax,) = fig.axes
    hists = [p for p in ax.patches if isinstance(p, Polygon)]
    assert len(hists) == 3
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert texts[0] == "SGD (Bagher 2012): median 0.900 (3 materials)"
    assert texts[1] == "ABC (Löw 2012): median 0.400 (3 materials)"
    assert texts[2] == "lambert+ggx+diffraction (MAP): median 0.500 (3 materials), 2 unconverged"
    medians = sorted(float(ln.get_xdata()[0]) for ln in ax.get_lines())
    np.testing.assert_allclose(medians, [0.4, 0.5, 0.9])
    # each histogram counts its three materials over shared bins from 0
    for poly in hists:
        heights = poly.get_xy()[:, 1]
        assert heights.max() >= 1 and poly.get_xy()[:, 0].min() == pytest.approx(0.0)
    assert ax.get_ylabel() == "materials" and ax.get_xlabel().startswith("log-RMSE")


def test_bad_rows_are_refused():
    with pytest.raises(ValueError, match="no rows"):
        plot_fits([])
    bad = rows()
    bad[0]["log_rmse"] = "nan"
    with pytest.raises(ValueError, match="finite"):
        plot_fits(bad)
