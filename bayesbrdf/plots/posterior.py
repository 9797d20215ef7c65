"""Generic posterior plots of a run, drawn by arviz-plots 1.x and grouped by ensemble.

A run's ``posterior`` has dims ``(chain, draw)`` with chain = walker over all ensembles (52–128
walkers) and a coordinate ``ensemble`` on ``chain`` (:mod:`bayesbrdf.inference.results`).
Drawn as it is, arviz-plots gives one overlapping line per walker. What a reader needs to see is
whether the K independent ensembles agree, so the plots that compare chains (trace, rank,
forest, R-hat) use :func:`by_ensemble`, which restructures the posterior to chain = ensemble and
draw = (step, walker) stacked step-major. ESS is computed on the walkers themselves (stacking
walkers would put uncorrelated neighbours side by side and inflate it), the marginals and the
pair plot on the pooled draws.

| function | shows | data |
| --- | --- | --- |
| :func:`plot_trace` | trace and marginal per ensemble | :func:`by_ensemble` |
| :func:`plot_rank` | rank ECDF-PIT per ensemble | :func:`by_ensemble` |
| :func:`plot_forest` | intervals per ensemble, standardised | :func:`by_ensemble` |
| :func:`plot_rhat` | R-hat over the ensembles | :func:`by_ensemble` |
| :func:`plot_ess` | local (or quantile) ESS per parameter | walkers |
| :func:`plot_marginals` | pooled marginals with HDI and the truth when known | pooled |
| :func:`plot_pair` | pair plot with marginals and the truth when known | pooled |

Each takes a :class:`bayesbrdf.Run` or its DataTree, returns an arviz-plots
:class:`~arviz_plots.PlotCollection` (a :class:`~arviz_plots.PlotMatrix` for the pair plot) and
passes other keyword arguments to the arviz-plots function; save with ``pc.savefig(path)`` or
:func:`bayesbrdf.plots.save_figure`. arviz-plots draws through pyplot: close the figure
(``matplotlib.pyplot.close(pc.viz["figure"].item())``) when drawing many.
"""

import numpy as np

from bayesbrdf.plots._style import as_tree, figure_of, parameter_label, quiet_arviz

__all__ = [
    "by_ensemble",
    "plot_ess",
    "plot_forest",
    "plot_marginals",
    "plot_pair",
    "plot_rank",
    "plot_rhat",
    "plot_trace",
    "scalar_names",
]

TRUTH_COLOUR = "C3"


def scalar_names(run, var_names=None) -> list[str]:
    """The posterior's scalar parameters (dims ``(chain, draw)``), or ``var_names`` checked.

    Parameters
    ----------
    run : bayesbrdf.Run or xarray.DataTree
        A run.
    var_names : sequence of str, optional
        Names to check; default every scalar posterior variable.

    Returns
    -------
    list of str

    Raises
    ------
    ValueError
        For a name that is not a scalar posterior variable.

    See Also
    --------
    by_ensemble

    Examples
    --------
    >>> scalar_names(run)  # doctest: +SKIP
    ['kd_R', 'kd_G', 'kd_B', 'alpha', ..., 'sigma0']
    """
    post = as_tree(run)["posterior"]
    scalar = [str(n) for n, v in post.data_vars.items() if v.dims == ("chain", "draw")]
    if var_names is None:
        return scalar
    var_names = [var_names] if isinstance(var_names, str) else list(var_names)
    missing = [n for n in var_names if n not in scalar]
    if missing:
        raise ValueError(f"no scalar posterior variable {missing[0]!r}; have {', '.join(scalar)}")
    return var_names


def by_ensemble(run, var_names=None):
    """The run's posterior with one chain per ensemble, for arviz's chain-comparing plots.

    Ensemble ``e``'s walkers ``w`` and kept steps ``t`` become chain ``e`` and draw
    ``t · W + w`` (step-major, so the draw axis runs in sampling order and a trace shows each
    ensemble as one band over time). arviz then colours, ranks and computes R-hat per
    ensemble: the K ensembles are the independent chains, the walkers of one ensemble are not.
    Do not compute ESS on it (neighbouring draws are different walkers; use the run itself).

    Parameters
    ----------
    run : bayesbrdf.Run or xarray.DataTree
        A run, posterior dims ``(chain, draw)``, optional coordinate ``ensemble`` on ``chain``
        (without it every walker is its own ensemble).
    var_names : sequence of str, optional
        Variables to keep; default every scalar posterior variable.

    Returns
    -------
    xarray.DataTree
        A ``posterior`` group with dims ``chain`` (the ensemble labels) and ``draw``
        (``steps × walkers per ensemble``), and the run's root attributes.

    Raises
    ------
    ValueError
        When the ensembles have different numbers of walkers, or for an unknown name.

    See Also
    --------
    plot_trace, plot_rank, plot_forest, plot_rhat

    Examples
    --------
    >>> import arviz_plots  # doctest: +SKIP
    >>> pc = arviz_plots.plot_forest(bb.plots.by_ensemble(run))  # doctest: +SKIP
    """
    import xarray as xr

    tree = as_tree(run)
    names = scalar_names(tree, var_names)
    post = tree["posterior"].to_dataset()
    n_chain, n_draw = post.sizes["chain"], post.sizes["draw"]
    if "ensemble" in post.coords:
        ens = np.asarray(post.coords["ensemble"].values)
    else:
        ens = np.arange(n_chain)
    labels, counts = np.unique(ens, return_counts=True)
    if counts.min() != counts.max():
        raise ValueError(f"ensembles of unequal size ({counts.min()} to {counts.max()} walkers)")
    walkers = int(counts[0])
    data = {}
    for n in names:
        x = np.asarray(post[n].values)  # (chain, draw)
        stacked = np.stack([x[ens == e] for e in labels])  # (K, W, T)
        data[n] = (("chain", "draw"), stacked.transpose(0, 2, 1).reshape(len(labels), -1))
    ds = xr.Dataset(
        data,
        coords={"chain": labels, "draw": np.arange(walkers * n_draw)},
        attrs={"walkers_per_ensemble": walkers, "steps": n_draw, "draw_order": "step-major"},
    )
    return xr.DataTree.from_dict({"/": xr.Dataset(attrs=dict(tree.attrs)), "posterior": ds})


def _labeller():
    from arviz_base.labels import BaseLabeller

    class UnitLabeller(BaseLabeller):
        """arviz labels with the parameters' units."""

        def var_name_to_str(self, var_name):
            return parameter_label(str(var_name)) if var_name is not None else var_name

    return UnitLabeller()


def _run_truths(tree, truths) -> dict[str, float]:
    if truths is not None:
        return {str(k): float(v) for k, v in dict(truths).items()}
    from bayesbrdf.prediction import run_truth

    return run_truth(tree) or {}


def _pooled(tree, names):
    """The posterior's draws of ``names`` as one chain (walker-major), for pooled plots."""
    import xarray as xr

    post = tree["posterior"]
    data = {n: (("chain", "draw"), np.asarray(post[n].values).reshape(1, -1)) for n in names}
    n = next(iter(data.values()))[1].shape[1]
    ds = xr.Dataset(data, coords={"chain": [0], "draw": np.arange(n)})
    return xr.DataTree.from_dict({"/": xr.Dataset(attrs=dict(tree.attrs)), "posterior": ds})


def _common(kwargs: dict, target, figsize: tuple[float, float]) -> dict:
    """arviz-plots options: matplotlib, labels with units, a figure sized for its panels."""
    kwargs.setdefault("backend", "matplotlib")
    kwargs.setdefault("labeller", _labeller())
    if target is None:
        kwargs.setdefault("figure_kwargs", {"figsize": figsize, "layout": "constrained"})
    return kwargs


def _wrapped(n: int) -> tuple[float, float]:
    """Figure size of ``n`` panels wrapped four to a row (arviz-plots' default wrap)."""
    cols = min(max(n, 1), 4)
    return (3.4 * cols, 2.6 * -(-n // 4) + 0.4)


def _tidy(pc, *, n_ticks: int = 4, rotate: float = 0.0):
    """Few plain ticks per axis (arviz's defaults crowd narrow panels with offset notation)."""
    from matplotlib.ticker import MaxNLocator, ScalarFormatter

    for ax in figure_of(pc).axes:
        for axis in (ax.xaxis, ax.yaxis):
            if not len(axis.get_majorticklocs()) or not axis.get_visible():
                continue  # an axis arviz-plots removed stays removed
            axis.set_major_locator(MaxNLocator(n_ticks))
            if isinstance(axis.get_major_formatter(), ScalarFormatter):
                axis.get_major_formatter().set_useOffset(False)
        if rotate:
            ax.tick_params(axis="x", labelrotation=rotate)
    return pc


def plot_trace(run, *, var_names=None, grouped: bool = True, plot_collection=None, **kwargs):
    """Trace and marginal density of each parameter, one line per ensemble.

    Parameters
    ----------
    run : bayesbrdf.Run or xarray.DataTree
        A run.
    var_names : sequence of str, optional
        Parameters to show; default every scalar posterior variable.
    grouped : bool
        One line per ensemble through :func:`by_ensemble` (default); False draws every walker.
    plot_collection : arviz_plots.PlotCollection, optional
        Draw into it (arviz-plots' target).
    **kwargs
        Passed to :func:`arviz_plots.plot_trace_dist`.

    Returns
    -------
    arviz_plots.PlotCollection
        Rows per parameter: marginal (left) and trace (right); colour and line style =
        ensemble, with a legend titled ``ensemble``.

    See Also
    --------
    arviz_plots.plot_trace_dist, by_ensemble, plot_rank

    Examples
    --------
    >>> pc = bb.plots.plot_trace(run, var_names=["alpha", "sigma0"])  # doctest: +SKIP
    >>> pc.savefig("trace.png")  # doctest: +SKIP
    """
    import arviz_plots

    tree = as_tree(run)
    names = scalar_names(tree, var_names)
    data = by_ensemble(tree, names) if grouped else tree
    if grouped and plot_collection is None:
        kwargs.setdefault("aes", {"color": ["chain"], "linestyle": ["chain"]})
    with quiet_arviz():
        pc = arviz_plots.plot_trace_dist(
            data,
            var_names=names,
            plot_collection=plot_collection,
            **_common(kwargs, plot_collection, (12.0, 1.8 * len(names) + 0.8)),
        )
        if grouped:
            pc.add_legend("chain", title="ensemble")
    if grouped and "xlabel_trace" in pc.viz.children:
        for text in pc.viz.children["xlabel_trace"].data_vars.values():
            text.item().set_text("draw (kept step × walkers + walker)")
    return _tidy(pc)


def plot_rank(run, *, var_names=None, grouped: bool = True, plot_collection=None, **kwargs):
    """Rank plots (fractional-rank ECDF-PIT with a simultaneous band), one line per ensemble.

    Each line is an ensemble's ranks among all draws; inside the band the ensembles sample
    the same distribution.

    Parameters
    ----------
    run : bayesbrdf.Run or xarray.DataTree
        A run.
    var_names : sequence of str, optional
        Parameters to show; default every scalar posterior variable.
    grouped : bool
        Rank per ensemble (default); False ranks every walker.
    plot_collection : arviz_plots.PlotCollection, optional
        Draw into it.
    **kwargs
        Passed to :func:`arviz_plots.plot_rank`.

    Returns
    -------
    arviz_plots.PlotCollection
        One panel per parameter; colour = ensemble, with a legend titled ``ensemble``.

    See Also
    --------
    arviz_plots.plot_rank, plot_trace, plot_rhat

    Examples
    --------
    >>> pc = bb.plots.plot_rank(run)  # doctest: +SKIP
    """
    import arviz_plots

    tree = as_tree(run)
    names = scalar_names(tree, var_names)
    data = by_ensemble(tree, names) if grouped else tree
    with quiet_arviz():
        pc = arviz_plots.plot_rank(
            data,
            var_names=names,
            plot_collection=plot_collection,
            **_common(kwargs, plot_collection, _wrapped(len(names))),
        )
        if grouped and plot_collection is None:
            pc.add_legend("chain", title="ensemble")
    return pc


def plot_forest(
    run,
    *,
    var_names=None,
    grouped: bool = True,
    standardize: bool = True,
    plot_collection=None,
    **kwargs,
):
    """Forest plot: each parameter's interval per ensemble, on a shared standardised axis.

    The parameters of one model span many orders of magnitude (``alpha`` ~ 0.05, ``psd_b`` ~
    2 µm), so by default each is shown as ``(value − pooled mean) / pooled sd``: ensembles that
    agree line up within a fraction of 1.

    Parameters
    ----------
    run : bayesbrdf.Run or xarray.DataTree
        A run.
    var_names : sequence of str, optional
        Parameters to show; default every scalar posterior variable.
    grouped : bool
        One interval per ensemble (default); False one per walker.
    standardize : bool
        Centre and scale each parameter by its pooled mean and sd (default); False shows
        natural units.
    plot_collection : arviz_plots.PlotCollection, optional
        Draw into it.
    **kwargs
        Passed to :func:`arviz_plots.plot_forest` (e.g. ``combined=True`` pools).

    Returns
    -------
    arviz_plots.PlotCollection
        Columns ``labels`` and ``forest``; colour = ensemble, with a legend titled ``ensemble``.

    See Also
    --------
    arviz_plots.plot_forest, by_ensemble

    Examples
    --------
    >>> pc = bb.plots.plot_forest(run)  # doctest: +SKIP
    """
    import arviz_plots

    tree = as_tree(run)
    names = scalar_names(tree, var_names)
    data = by_ensemble(tree, names) if grouped else tree
    if standardize:
        post = data["posterior"].to_dataset()[names]
        sd = post.std().where(lambda s: s > 0, 1.0)
        scaled = ((post - post.mean()) / sd).assign_attrs(post.attrs)
        data = data.copy()
        data["posterior"] = scaled
    with quiet_arviz():
        n_lines = len(names) * (data["posterior"].sizes["chain"] if grouped else 1)
        if grouped and plot_collection is None:
            kwargs.setdefault("aes", {"color": ["chain"]})
        pc = arviz_plots.plot_forest(
            data,
            var_names=names,
            plot_collection=plot_collection,
            **_common(kwargs, plot_collection, (9.0, min(max(0.22 * n_lines + 1.2, 3.0), 30.0))),
        )
        if grouped and plot_collection is None:
            pc.add_legend("chain", title="ensemble")
    if standardize:
        ax = pc.viz["plot"].sel(column="forest").item()
        ax.set_xlabel("(value − pooled mean) / pooled sd")
    return pc


def plot_ess(run, *, var_names=None, kind: str = "local", plot_collection=None, **kwargs):
    """Effective sample size per parameter, computed over the walkers (arviz's estimator).

    Parameters
    ----------
    run : bayesbrdf.Run or xarray.DataTree
        A run.
    var_names : sequence of str, optional
        Parameters to show; default every scalar posterior variable.
    kind : {"local", "quantile"}
        Local ESS of small intervals, or ESS of quantiles.
    plot_collection : arviz_plots.PlotCollection, optional
        Draw into it.
    **kwargs
        Passed to :func:`arviz_plots.plot_ess` (e.g. ``min_ess=400``, ``relative=True``).

    Returns
    -------
    arviz_plots.PlotCollection
        One panel per parameter.

    See Also
    --------
    arviz_plots.plot_ess, plot_rhat

    Examples
    --------
    >>> pc = bb.plots.plot_ess(run, kind="quantile")  # doctest: +SKIP
    """
    import arviz_plots

    tree = as_tree(run)
    names = scalar_names(tree, var_names)
    with quiet_arviz():
        return arviz_plots.plot_ess(
            tree,
            var_names=names,
            kind=kind,
            plot_collection=plot_collection,
            **_common(kwargs, plot_collection, _wrapped(len(names))),
        )


def plot_rhat(run, *, var_names=None, plot_collection=None, **kwargs):
    """The distribution (ECDF) over parameters of rank-normalised R-hat across the ensembles.

    R-hat is computed with chain = ensemble (:func:`by_ensemble`); the reference line is
    arviz's recommended bound (1.01). :func:`bayesbrdf.summarize` reports the nested R-hat.

    Parameters
    ----------
    run : bayesbrdf.Run or xarray.DataTree
        A run.
    var_names : sequence of str, optional
        Parameters to include; default every scalar posterior variable.
    plot_collection : arviz_plots.PlotCollection, optional
        Draw into it.
    **kwargs
        Passed to :func:`arviz_plots.plot_convergence_dist`.

    Returns
    -------
    arviz_plots.PlotCollection
        One panel.

    See Also
    --------
    arviz_plots.plot_convergence_dist, plot_ess, plot_rank

    Examples
    --------
    >>> pc = bb.plots.plot_rhat(run)  # doctest: +SKIP
    """
    import arviz_plots

    tree = as_tree(run)
    names = scalar_names(tree, var_names)
    kwargs.setdefault("diagnostics", ["rhat_rank"])
    with quiet_arviz():
        return arviz_plots.plot_convergence_dist(
            by_ensemble(tree, names),
            var_names=names,
            plot_collection=plot_collection,
            **_common(kwargs, plot_collection, (6.0, 3.6)),
        )


def _add_truths(pc, names, truth) -> None:
    import arviz_plots

    values = {n: truth[n] for n in names if n in truth}
    if values:
        arviz_plots.add_lines(pc, values, visuals={"ref_line": {"color": TRUTH_COLOUR}})


def plot_marginals(run, *, var_names=None, truths=None, plot_collection=None, **kwargs):
    """Marginal posteriors of the pooled draws with the 94 % HDI and, when known, the truth.

    Parameters
    ----------
    run : bayesbrdf.Run or xarray.DataTree
        A run.
    var_names : sequence of str, optional
        Parameters to show; default every scalar posterior variable.
    truths : mapping of str to float, optional
        True values by name (red lines); default the run's own truth (a synthetic source),
        ``{}`` for none.
    plot_collection : arviz_plots.PlotCollection, optional
        Draw into it.
    **kwargs
        Passed to :func:`arviz_plots.plot_dist`.

    Returns
    -------
    arviz_plots.PlotCollection
        One panel per parameter; the truths are its ``ref_line`` visuals.

    See Also
    --------
    arviz_plots.plot_dist, plot_pair

    Examples
    --------
    >>> pc = bb.plots.plot_marginals(run, truths={"alpha": 0.08})  # doctest: +SKIP
    """
    import arviz_plots

    tree = as_tree(run)
    names = scalar_names(tree, var_names)
    kwargs.setdefault("ci_prob", 0.94)
    with quiet_arviz():
        pc = arviz_plots.plot_dist(
            _pooled(tree, names),
            var_names=names,
            plot_collection=plot_collection,
            **_common(kwargs, plot_collection, _wrapped(len(names))),
        )
        _add_truths(pc, names, _run_truths(tree, truths))
    return _tidy(pc)


def plot_pair(run, *, var_names=None, truths=None, plot_matrix=None, **kwargs):
    """Pair (corner) plot of the pooled draws with marginals and, when known, the truth.

    Parameters
    ----------
    run : bayesbrdf.Run or xarray.DataTree
        A run.
    var_names : sequence of str, optional
        Parameters to show; default the scalar ones without ``sigma0``.
    truths : mapping of str to float, optional
        True values by name (red lines on the diagonal); default the run's own truth,
        ``{}`` for none.
    plot_matrix : arviz_plots.PlotMatrix, optional
        Draw into it (arviz-plots' target).
    **kwargs
        Passed to :func:`arviz_plots.plot_pair`.

    Returns
    -------
    arviz_plots.PlotMatrix
        K × K panels (lower triangle and diagonal), axis labels with units.

    See Also
    --------
    arviz_plots.plot_pair, plot_marginals

    Examples
    --------
    >>> pm = bb.plots.plot_pair(run, var_names=["alpha", "psd_b"])  # doctest: +SKIP
    """
    import arviz_plots

    tree = as_tree(run)
    if var_names is None:
        var_names = [n for n in scalar_names(tree) if n != "sigma0"]
    names = scalar_names(tree, var_names)
    kwargs.setdefault("marginal", True)
    import arviz_base

    side = min(2.2 * len(names) + 0.8, 24.0)
    limit = max(arviz_base.rcParams["plot.max_subplots"], len(names) ** 2)
    with quiet_arviz(), arviz_base.rc_context({"plot.max_subplots": limit}):
        pm = arviz_plots.plot_pair(
            _pooled(tree, names),
            var_names=names,
            plot_matrix=plot_matrix,
            **_common(kwargs, plot_matrix, (side, side)),
        )
    _tidy(pm, n_ticks=3, rotate=35.0)
    truth = _run_truths(tree, truths)
    axes = pm.viz["plot"]
    for i, n in enumerate(names):  # the truth: a vertical line on the diagonal, a cross below
        if n not in truth:
            continue
        axes.isel(row_index=i, col_index=i).item().axvline(
            truth[n], color=TRUTH_COLOUR, linewidth=1.4
        )
        for j, m in enumerate(names[:i]):
            if m in truth:
                ax = axes.isel(row_index=i, col_index=j).item()
                ax.axvline(truth[m], color=TRUTH_COLOUR, linewidth=0.8)
                ax.axhline(truth[n], color=TRUTH_COLOUR, linewidth=0.8)
    if any(n in truth for n in names):
        pm.viz["figure"].item().suptitle("posterior (red: truth)", fontsize=11)
    return pm
