"""bench.inclusion: the ROC of the derivative test's inclusion rule, and its operating point."""

import itertools

import numpy as np
import pytest

from bayesbrdf.bench.inclusion import (
    DELTA_GRID,
    PRIOR_GRID,
    WAYS,
    count_key,
    draw_material,
    operating_point,
    roc,
)


def test_roc_counts_every_threshold_like_a_brute_force_sweep():
    rng = np.random.default_rng(0)
    pos, neg = rng.integers(0, 50, 30), rng.integers(0, 30, 40)
    t, tpr, fpr = roc(pos, neg)
    assert np.all(np.diff(t) > 0) and tpr[-1] == 0.0 == fpr[-1]
    for ti, a, b in zip(t, tpr, fpr, strict=True):
        assert a == np.mean(pos >= ti) and b == np.mean(neg >= ti)


def _rows(rng):
    """Lobe materials score high, no-lobe ones low except a 'beckmann' way that scores higher."""
    rows = []
    for i, way, cls in itertools.product(range(40), WAYS, ("lobe", "none")):
        base = 400 if cls == "lobe" else (150 if way == "beckmann" else 10)
        row = {"index": i, "class": cls, "way": way}
        for p, d in itertools.product(PRIOR_GRID, DELTA_GRID):
            row[count_key(p, d)] = float(rng.poisson(base * (1.0 - 0.3 * d) / (1 + 5 * (p - 0.9))))
        rows.append(row)
    return rows


def test_the_operating_point_is_the_best_rule_whose_worst_way_stays_below_five_percent():
    rows = _rows(np.random.default_rng(1))
    best = operating_point(rows)
    assert best["worst_fpr"] <= 0.05
    assert max(best["fpr_by_way"].values()) == best["worst_fpr"]
    # brute force over candidates and thresholds
    top = 0.0
    for p, d in itertools.product(PRIOR_GRID, DELTA_GRID):
        key = count_key(p, d)
        for t in range(0, 800):
            fprs = [np.mean([r[key] >= t for r in rows if r["class"] == "none" and r["way"] == w])
                    for w in WAYS]  # fmt: skip
            if max(fprs) <= 0.05:
                top = max(top, np.mean([r[key] >= t for r in rows if r["class"] == "lobe"]))
    assert best["tpr"] == pytest.approx(top)
    # the beckmann way's false positives, not the pooled rate, set the threshold
    assert best["min_cells"] > 150


def test_lobe_and_no_lobe_materials_differ_only_by_the_lobe():
    with_lobe, truth = draw_material(3, "lobe", "ggx")
    without, truth0 = draw_material(3, "none", "ggx")
    assert truth["alpha"] == truth0["alpha"] and truth["noise"] == truth0["noise"]
    assert "psd_A" in truth and "psd_A" not in truth0
    m = without.mask & (without.values > 0)
    ratio = with_lobe.values[m] / without.values[m]  # the same noise draw in both
    assert ratio.min() >= 1.0 - 1e-12 and ratio.max() > 1.01


def test_the_inclusion_roc_figure_shows_each_rule_and_way():
    from bayesbrdf.bench.inclusion import roc_curves
    from bayesbrdf.plots import plot_inclusion_roc

    rows = _rows(np.random.default_rng(2))
    today = {"prior_min": 0.9, "delta_min": 0.3, "min_cells": 200}
    curves = {"chosen": roc_curves(rows, operating_point(rows)), "today": roc_curves(rows, today)}
    fpr, tpr, i = curves["today"]["ways"]["pooled"]
    t, tpr_all, fpr_all = roc(
        np.array([r[count_key(0.9, 0.3)] for r in rows if r["class"] == "lobe"]),
        np.array([r[count_key(0.9, 0.3)] for r in rows if r["class"] == "none"]),
    )
    np.testing.assert_array_equal(tpr, tpr_all)
    np.testing.assert_array_equal(fpr, fpr_all)
    assert t[i] >= 200 and (i == 0 or t[i - 1] < 200)
    fig = plot_inclusion_roc(curves)
    axes = fig.axes
    assert len(axes) == 2
    assert "≥ 200 cells" in axes[1].get_title()
    labels = [ln.get_label() for ln in axes[0].get_lines() if not ln.get_label().startswith("_")]
    assert labels[: 1 + len(WAYS)] == ["pooled", *WAYS]
    pooled = axes[0].get_lines()[0]
    assert pooled.get_xdata()[0] == 1.0 and pooled.get_ydata()[-1] == 0.0
