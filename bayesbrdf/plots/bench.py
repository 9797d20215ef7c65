"""Benchmark figures: accuracy against time per knob, the likelihood's cost, the inclusion ROC."""

from collections.abc import Mapping

import numpy as np

from bayesbrdf.plots._style import label_1_2_5, new_figure

__all__ = ["plot_accuracy_fronts", "plot_inclusion_roc", "plot_likelihood_bench"]

#: (column, axis label, scale); rows without ``pred_error_knob`` use their ``pred_error``.
_FRONT_METRICS = (
    ("pred_error_knob", "prediction error the knob adds (vs its exact setting)", "log"),
    ("post_error", "posterior error (max |mean − truth| / sd)", "log"),
    ("covered", "share of parameters in the 94 % HDI", "linear"),
)


def _as_float(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def _pareto(t: np.ndarray, e: np.ndarray, *, larger_is_better: bool) -> np.ndarray:
    """Points not dominated by a faster and at least as accurate one."""
    score = -e if larger_is_better else e
    keep = np.ones(t.size, dtype=bool)
    for i in range(t.size):
        better = (t <= t[i]) & (score <= score[i]) & ((t < t[i]) | (score < score[i]))
        keep[i] = not better.any()
    return keep


def plot_accuracy_fronts(rows, *, defaults: Mapping[str, str] | None = None, fig=None):
    """Accuracy against wall time for each knob of DESIGN §9, one front per knob.

    Three panels share a logarithmic time axis: the prediction error a knob's setting adds
    (``pred_error_knob``; zeros, the knob's own exact setting and knobs that do not change the
    model, are left out of the log axis), the posterior error (max over physical parameters of
    |mean − truth| / sd) and the HDI coverage. Each knob's settings are joined in order of time
    and labelled with their value; filled markers are the knob's Pareto front (no faster
    setting is at least as accurate), hollow ones are dominated; a knob's default value, if
    given, is ringed.

    Parameters
    ----------
    rows : sequence of mapping
        Rows with ``knob``, ``value``, ``wall_s``, ``pred_error_knob`` (or ``pred_error``),
        ``post_error``, ``covered`` (strings as read by :class:`csv.DictReader` are converted;
        missing or non-numeric values are skipped in that panel).
    defaults : mapping of str to str, optional
        The default value of each knob, to mark.
    fig : matplotlib.figure.Figure or matplotlib.figure.SubFigure, optional
        Draw into this figure; default a new one.

    Returns
    -------
    matplotlib.figure.Figure or matplotlib.figure.SubFigure
        Three panels: ``pred_error_knob``, ``post_error``, ``covered`` against wall time.

    Raises
    ------
    ValueError
        For no rows, or rows without ``knob``, ``value`` or ``wall_s``.

    See Also
    --------
    bayesbrdf.bench.accuracy.bench_accuracy : writes the rows (``accuracy_vs_time.csv``).

    Examples
    --------
    >>> import csv  # doctest: +SKIP
    >>> rows = list(csv.DictReader(open("results/accuracy_vs_time.csv")))  # doctest: +SKIP
    >>> fig = bb.plots.plot_accuracy_fronts(rows)  # doctest: +SKIP
    """
    from matplotlib.ticker import FuncFormatter

    rows = [dict(r) for r in rows]
    if not rows:
        raise ValueError("no rows to plot")
    for key in ("knob", "value", "wall_s"):
        if any(key not in r for r in rows):
            raise ValueError(f"every row needs {key!r}")
    defaults = dict(defaults or {})
    knobs = list(dict.fromkeys(str(r["knob"]) for r in rows))
    labels: dict[tuple, tuple] = {}
    fig = new_figure(fig, 18.0, 5.2)
    axes = fig.subplots(1, len(_FRONT_METRICS), squeeze=False)[0]
    for k_i, knob in enumerate(knobs):
        colour = f"C{k_i % 10}"
        sel = [r for r in rows if str(r["knob"]) == knob]
        t_all = np.array([_as_float(r["wall_s"]) for r in sel])
        values = [str(r["value"]) for r in sel]
        for ax, (key, _, _) in zip(axes, _FRONT_METRICS, strict=True):
            if key == "pred_error_knob":  # rows written before that column existed
                e_all = np.array([_as_float(r.get(key, r.get("pred_error"))) for r in sel])
            else:
                e_all = np.array([_as_float(r.get(key)) for r in sel])
            ok = np.isfinite(t_all) & (t_all > 0) & np.isfinite(e_all)
            if key != "covered":
                ok &= e_all > 0
            if not ok.any():
                continue
            t, e = t_all[ok], e_all[ok]
            vals = [v for v, o in zip(values, ok, strict=True) if o]
            order = np.argsort(t, kind="stable")
            t, e, vals = t[order], e[order], [vals[i] for i in order]
            front = _pareto(t, e, larger_is_better=key == "covered")
            ax.plot(t, e, color=colour, linewidth=1.0, alpha=0.7, label=knob)
            ax.scatter(t[front], e[front], color=colour, s=28, zorder=3)
            ax.scatter(t[~front], e[~front], facecolors="none", edgecolors=colour, s=28, zorder=3)
            for ti, ei, v in zip(t, e, vals, strict=True):
                labels.setdefault((id(ax), ti, ei), (ax, []))[1].append((v, colour))
                if defaults.get(knob) == v:
                    ax.scatter(
                        [ti],
                        [ei],
                        s=140,
                        facecolors="none",
                        edgecolors="k",
                        linewidths=1.2,
                        zorder=4,
                    )
    # one label per point; settings that share a point (e.g. every knob at its default, which
    # is one and the same run) are joined
    for (_, ti, ei), (ax, items) in labels.items():
        colour = items[0][1] if len(items) == 1 else "k"
        text = ", ".join(dict.fromkeys(v for v, _ in items))
        ax.annotate(
            text, (ti, ei), textcoords="offset points", xytext=(3, 3), fontsize=7, color=colour
        )
    plain = FuncFormatter(lambda v, _: f"{v:g}")

    def _minor(v, _):  # label 2 and 5 times a power of ten, as the major ticks of short spans
        lead = round(v / 10.0 ** np.floor(np.log10(v))) if v > 0 else 0
        return f"{v:g}" if lead in (2, 5) else ""

    for ax, (key, label, scale) in zip(axes, _FRONT_METRICS, strict=True):
        ax.set_xscale("log")
        ax.set_yscale(scale)
        ax.xaxis.set_major_formatter(plain)
        lo, hi = ax.get_xlim()
        short = lo > 0 and hi / lo < 10.0  # under a decade: label every minor tick
        ax.xaxis.set_minor_formatter(plain if short else FuncFormatter(_minor))
        if scale == "log":
            y_lo, y_hi = ax.get_ylim()
            wide = y_lo > 0 and y_hi / y_lo > 1e3  # over three decades: powers of ten only
            label_1_2_5(ax.yaxis, subs=(1.0,) if wide else (1.0, 2.0, 5.0))
        if key == "covered":
            ax.set_ylim(-0.03, 1.03)
        ax.set_xlabel("wall time (s, log scale)")
        ax.set_ylabel(label)
        ax.set_title(f"{key} against time, one front per knob", fontsize=10)
        ax.grid(True, which="both", alpha=0.25)
    title = "knob (ringed: default)" if defaults else "knob"
    fullest = max(axes, key=lambda a: len(a.get_lines()))  # the panel with every knob
    fullest.legend(fontsize=8, title=title, title_fontsize=8)
    return fig


def plot_likelihood_bench(result, *, ax=None):
    """The likelihood benchmark's cost per point (``bayesbrdf bench likelihood``).

    Parameters
    ----------
    result : mapping
        The benchmark's JSON (``ns_per_point``, ``ns_per_point_default``, optionally
        ``ns_per_point_numpy`` and ``cpu_ns_per_point``, ``workload``, ``machine``).
    ax : matplotlib.axes.Axes, optional
        Draw into these axes; default a new figure with one panel.

    Returns
    -------
    matplotlib.figure.Figure or matplotlib.figure.SubFigure
        The figure of the panel (``ax``'s figure if given): one bar per timing, log scale.

    See Also
    --------
    bayesbrdf.bench.likelihood.bench_likelihood : computes the result.

    Examples
    --------
    >>> import json  # doctest: +SKIP
    >>> fig = bb.plots.plot_likelihood_bench(json.load(open("bench.json")))  # doctest: +SKIP
    """
    wl = result.get("workload", {})
    k = wl.get("K", "?")
    bars = [
        ("default: α-tabulated exact φd mean", result["ns_per_point_default"]),
        (f"quadrature, K = {k}", result["ns_per_point"]),
    ]
    if "cpu_ns_per_point" in result:
        bars.append((f"quadrature K = {k}, CPU time of all threads", result["cpu_ns_per_point"]))
    if "ns_per_point_numpy" in result:
        bars.append((f"plain numpy, K = {k}", result["ns_per_point_numpy"]))
    if ax is None:
        fig = new_figure(None, 9.0, 0.6 * len(bars) + 1.8)
        ax = fig.subplots()
    else:
        fig = ax.get_figure()
    labels, values = zip(*bars, strict=True)
    y = np.arange(len(bars))[::-1]
    ax.barh(y, values, color=[f"C{i}" for i in range(len(bars))])
    for yi, v in zip(y, values, strict=True):
        ax.annotate(
            f"{v:.2f} ns",
            (v, yi),
            xytext=(4, 0),
            textcoords="offset points",
            va="center",
            fontsize=8,
        )
    ax.set_yticks(y, labels)
    ax.set_xscale("log")
    label_1_2_5(ax.xaxis)
    ax.set_xlim(min(values) / 3.0, max(values) * 2.0)
    ax.set_xlabel("ns per point (one model + Gaussian log-likelihood call / walkers × cells × 3)")
    m = result.get("machine", {})
    ax.set_title(
        f"likelihood cost: {wl.get('model', '')}, {wl.get('walkers', '?')} walkers, "
        f"{m.get('threads', '?')} threads, load {m.get('load_average', float('nan')):.1f}",
        fontsize=10,
    )
    return fig


def plot_inclusion_roc(curves: Mapping[str, Mapping], *, max_fpr: float = 0.05, fig=None):
    """ROC of the §4 inclusion rule, one panel per rule, one curve per generation way.

    Each curve is a count rule ``n cells ≥ t`` over every threshold t, for the lobe and no-lobe
    materials of one generation way (the pooled curve in black), with the panel's own
    threshold marked; the ``max_fpr`` line is dashed.

    Parameters
    ----------
    curves : mapping
        Panel title -> ``{"rule": {prior_min, delta_min, min_cells}, "ways": {way: (fpr, tpr,
        i)}}`` with ``i`` the index of the rule's threshold, as
        :func:`bayesbrdf.bench.inclusion.roc_curves` gives them (``"pooled"`` drawn black).
    max_fpr : float
        Where to draw the false-positive limit.
    fig : matplotlib.figure.Figure or matplotlib.figure.SubFigure, optional

    Returns
    -------
    matplotlib.figure.Figure or matplotlib.figure.SubFigure

    See Also
    --------
    bayesbrdf.bench.inclusion.bench_inclusion : the benchmark (``bayesbrdf bench inclusion``).

    Examples
    --------
    >>> from bayesbrdf.bench.inclusion import WAYS, roc_curves
    >>> rows = [{"class": c, "way": w, "n_pi0.9_delta0.5": n}
    ...         for c, n in (("lobe", 300), ("none", 10)) for w in WAYS]
    >>> rule = {"prior_min": 0.9, "delta_min": 0.5, "min_cells": 237}
    >>> fig = plot_inclusion_roc({"chosen": roc_curves(rows, rule)})
    >>> len(fig.axes)
    1
    """
    fig = new_figure(fig, 4.2 * len(curves), 4.0)
    axes = np.atleast_1d(fig.subplots(1, len(curves), sharey=True))
    for ax, (title, panel) in zip(axes, curves.items(), strict=True):
        for way, (fpr, tpr, i) in panel["ways"].items():
            style = {"color": "k", "lw": 2.0} if way == "pooled" else {"lw": 1.2}
            (line,) = ax.step(fpr, tpr, where="post", label=way, **style)
            ax.plot(fpr[i], tpr[i], "o", color=line.get_color(), ms=5)
        ax.axvline(max_fpr, color="0.5", ls="--", lw=0.8)
        rule = panel["rule"]
        ax.set_title(
            f"{title}: π > {rule['prior_min']:g}, Δ > {rule['delta_min']:g}, "
            f"≥ {rule['min_cells']} cells",
            fontsize=9,
        )
        ax.set_xlabel("false-positive rate (materials without a lobe)")
        ax.set_xlim(-0.02, 1.02)
        ax.set_ylim(-0.02, 1.02)
    axes[0].set_ylabel("true-positive rate (materials with a lobe)")
    axes[-1].legend(fontsize=8, loc="lower right")
    return fig
