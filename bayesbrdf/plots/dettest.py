"""Figures of the toolkit.

Every function imports matplotlib inside (``import bayesbrdf`` stays light) and draws on a
:class:`matplotlib.figure.Figure` with the Agg canvas, without pyplot: nothing changes the
user's backend or global state. Each returns the figure and, given ``path``, writes a PNG
atomically. Arguments after the data are keyword-only.

| function | shows |
| --- | --- |
| :func:`plot_dettest` | the derivative test's maps (the 2015 paper's figure 1) |
| :func:`plot_dettest_prior` | how the per-cell prior behaves: Δ, σ_N, π |
| :func:`plot_prior_curves` | the likelihood-ratio prior π(N) for a few N_S and σ |
| :func:`plot_trace` | trace and rank plots of a run, coloured by ensemble |
| :func:`plot_marginals` | marginal posteriors with 94 % HDIs and the truth when known |
| :func:`plot_corner` | pair plot (``corner``) with the truth when known |
| :func:`plot_ppc` | posterior predictive check over (θh, θd): y, model, standardised residual |
| :func:`plot_render` | lit spheres (the 2015 paper's figure 2(b)): measured, model, sd |
| :func:`plot_accuracy_fronts` | accuracy against wall time, one front per knob (DESIGN §9) |
| :func:`plot_likelihood_bench` | the likelihood benchmark's cost per point |
| :func:`plot_wavelength` | cells against f and x per channel (the 2015 paper's figure 2(a)) |

arviz-plots is not used: its matplotlib backend creates figures through pyplot. The numbers
(HDIs, nested R-hat, ESS) come from arviz-stats and :mod:`bayesbrdf.inference.diagnostics`.
"""

from collections.abc import Mapping

import numpy as np

from bayesbrdf.core.atomic import atomic_path

__all__ = [
    "parameter_label",
    "plot_accuracy_fronts",
    "plot_corner",
    "plot_dettest",
    "plot_dettest_prior",
    "plot_likelihood_bench",
    "plot_marginals",
    "plot_ppc",
    "plot_prior_curves",
    "plot_render",
    "plot_trace",
    "plot_wavelength",
]

_MASKED_GREY = "0.75"
_N_PANELS_DETTEST = 5
_THETA_H_TICKS = (0, 1, 2, 5, 10, 20, 30, 45, 60, 90)


def _cell_edges_deg(theta_h: np.ndarray, theta_d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cell edges in degrees: θh edges midway in ``u = sqrt(θh/(π/2))``, θd edges midway."""
    u = np.sqrt(np.asarray(theta_h) / (0.5 * np.pi))
    u_edges = np.concatenate([[0.0], 0.5 * (u[1:] + u[:-1]), [1.0]])
    h_edges = np.degrees(0.5 * np.pi * np.clip(u_edges, 0.0, 1.0) ** 2)
    td = np.asarray(theta_d)
    d_edges = np.degrees(np.concatenate([[0.0], 0.5 * (td[1:] + td[:-1]), [0.5 * np.pi]]))
    return h_edges, d_edges


def _sqrt_deg(x):
    return np.sqrt(np.clip(np.asarray(x, dtype=float), 0.0, None) / 90.0)


def _sqrt_deg_inverse(u):
    return 90.0 * np.asarray(u, dtype=float) ** 2


def _degree_axes(ax) -> None:
    """θd (x, linear) and θh (y, spaced like the MERL grid: uniform in sqrt θh), in degrees."""
    ax.set_yscale("function", functions=(_sqrt_deg, _sqrt_deg_inverse))
    ax.set_xlim(0, 90)
    ax.set_ylim(0, 90)
    ax.set_yticks(_THETA_H_TICKS)
    ax.set_yticklabels([f"{t:g}" for t in _THETA_H_TICKS])
    ax.set_xticks([0, 15, 30, 45, 60, 75, 90])
    ax.set_xlabel("θd (degrees)")
    ax.set_ylabel("θh (degrees, √ scale)")


def _save(fig, path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=fig.dpi)


def plot_dettest(results, *, names=None, path=None):
    """The 2015 paper's figure 1: the derivative test's maps, one row per source.

    Each row shows, over (θd, θh) in degrees: the BRDF ``log10 ρ̄`` (φd mean, green
    channel), the statistic N for R, G and B on a diverging ramp with symmetric limits
    (symmetric-log, linear within ±threshold, so the cells with ``|N|`` below the threshold
    are the pale centre and are outlined in black), and the discriminability Δ (contours at
    the test's Δ_min and at 0.3, the ``auto`` rule's bound). Masked cells are grey; the θh
    axis is spaced like the MERL grid (uniform in sqrt θh), where most cells lie.

    Parameters
    ----------
    results : DetTest or sequence of DetTest
        One result per row.
    names : sequence of str, optional
        Row titles; default each result's ``name``.
    path : str or os.PathLike, optional
        Write the figure there as PNG (atomically).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    if not isinstance(results, list | tuple):
        results = [results]
    if names is None:
        names = [r.name or f"source {i + 1}" for i, r in enumerate(results)]
    if len(names) != len(results):
        raise ValueError(f"{len(names)} names for {len(results)} results")

    fig = Figure(figsize=(19.0, 3.6 * len(results) + 0.4), dpi=100, layout="constrained")
    axes = fig.subplots(len(results), _N_PANELS_DETTEST, squeeze=False)
    for row, (res, name) in zip(axes, zip(results, names, strict=True), strict=True):
        _dettest_row(fig, row, res, name)
    if path is not None:
        _save(fig, path)
    return fig


def _dettest_row(fig, row, res, name: str) -> None:
    """Draw the five panels of one source."""
    from matplotlib import colormaps, colors

    h_edges, d_edges = _cell_edges_deg(res.theta_h, res.theta_d)
    th_deg, td_deg = np.degrees(res.theta_h), np.degrees(res.theta_d)

    def mesh(ax, values, mask, **kw):
        cmap = kw.pop("cmap").with_extremes(bad=_MASKED_GREY)
        data = np.ma.masked_array(values, mask=~mask)
        m = ax.pcolormesh(d_edges, h_edges, data, cmap=cmap, shading="flat", **kw)
        _degree_axes(ax)
        return m

    # BRDF, log scale (green channel): y = log(ρ̄ + ε) in log10.
    measured = res.measured[..., 1]
    m = mesh(row[0], res.log_rho[..., 1] / np.log(10.0), measured, cmap=colormaps["magma"])
    fig.colorbar(m, ax=row[0], label="log10(ρ̄ + ε)  (ρ̄ in 1/sr)")
    row[0].set_title(f"{name}: BRDF (G, φd mean)", fontsize=10)

    # N per channel: symmetric diverging ramp, linear inside ±threshold.
    thr = res.threshold
    norm = colors.SymLogNorm(linthresh=thr, linscale=1.0, vmin=-1.0, vmax=1.0, base=10)
    for c, ch in enumerate("RGB"):
        ax = row[1 + c]
        valid = res.valid[..., c]
        m = mesh(ax, res.N[..., c], valid, cmap=colormaps["RdBu_r"], norm=norm)
        below = (valid & (np.abs(res.N[..., c]) < thr)).astype(float)
        if 0.0 < below.mean() < 1.0:  # a contour needs both sides
            ax.contour(td_deg, th_deg, below, levels=[0.5], colors="k", linewidths=0.6)
        if valid.any():
            detail = f"|N| < {thr:g}: {below.sum() / valid.sum():.1%} of valid"
        else:
            detail = "no valid cell"
        ax.set_title(f"N, {ch}  ({detail})", fontsize=10)
        ticks = [-1.0, -0.1, -thr, 0.0, thr, 0.1, 1.0]
        cb = fig.colorbar(m, ax=ax, ticks=sorted(set(ticks)))
        cb.set_label("N (outline: |N| < threshold)")

    # Discriminability Δ.
    ax = row[4]
    m = mesh(ax, res.delta, res.valid.any(axis=-1), cmap=colormaps["viridis"])
    m.set_clim(0.0, 1.0)
    lo, hi = res.delta.min(), res.delta.max()
    levels = sorted(v for v in {res.min_discriminability, 0.3} if lo < v < hi)
    if levels:
        cs = ax.contour(td_deg, th_deg, res.delta, levels=levels, colors="w", linewidths=0.8)
        ax.clabel(cs, fmt="Δ=%.1f", fontsize=7)
    ax.set_title("discriminability Δ", fontsize=10)
    fig.colorbar(m, ax=ax, label="Δ = sin θh sin θd / |t|")


# ---- shared helpers for runs --------------------------------------------------------------------

#: Units of the parameters (DESIGN §2.6), by base name; "1" = dimensionless.
_UNITS = {
    "kd": "1",
    "alpha": "1",
    "ks": "1",
    "F0": "1",
    "n": "1",
    "k": "1",
    "eta": "1",
    "psd_A": "1/sr",
    "psd_b": "µm",
    "psd_c": "1",
    "sigma0": "log units",
    "nu": "1",
    "lambda_R_over_G": "1",
    "lambda_B_over_G": "1",
    "sigma_rms": "µm",
}


def parameter_label(name: str) -> str:
    """Axis label of a parameter with its unit, e.g. ``"psd_b (µm)"``.

    Parameters
    ----------
    name : str
        A parameter name of DESIGN §2.6 (``alpha``, ``psd_A_R``, ``sigma0``, ...).
    """
    base = name
    for suffix in ("_R", "_G", "_B"):
        if name.endswith(suffix) and name[: -len(suffix)] in _UNITS:
            base = name[: -len(suffix)]
    unit = _UNITS.get(base)
    return f"{name} ({unit})" if unit else name


def _scalar_names(run, var_names) -> list[str]:
    post = run["posterior"]
    scalar = [n for n, v in post.data_vars.items() if v.dims == ("chain", "draw")]
    if var_names is None:
        return scalar
    missing = [n for n in var_names if n not in scalar]
    if missing:
        raise ValueError(f"no scalar posterior variable {missing[0]!r}; have {', '.join(scalar)}")
    return list(var_names)


def _run_truths(run, truths) -> dict[str, float]:
    """``truths`` if given (a mapping; ``{}`` for none), else the run's own truth if any."""
    if truths is not None:
        return {str(k): float(v) for k, v in dict(truths).items()}
    from bayesbrdf.prediction import run_truth

    return run_truth(run) or {}


def _ensembles(run) -> np.ndarray:
    post = run["posterior"]
    if "ensemble" in post.coords:
        return np.asarray(post.coords["ensemble"].values, dtype=int)
    return np.zeros(post.sizes["chain"], dtype=int)


def _ensemble_colours(n: int) -> list:
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


def _new_figure(width: float, height: float, *, dpi: int = 100, layout: str | None = "constrained"):
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), dpi=dpi, layout=layout)


def _label_1_2_5(axis, subs: tuple[float, ...] = (1.0, 2.0, 5.0)) -> None:
    """Label a log axis at ``subs`` (1, 2, 5) × 10^k in plain numbers; no minor labels."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    axis.set_major_locator(LogLocator(subs=subs))
    axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    axis.set_minor_formatter(NullFormatter())


def _finish(fig, path):
    if path is not None:
        _save(fig, path)
    return fig


# ---- the derivative test's prior ----------------------------------------------------------------


def plot_dettest_prior(results, *, channel: str = "G", names=None, path=None):
    """How the derivative test's per-cell prior behaves, one row per source.

    Panels over (θd, θh) in degrees: the discriminability Δ, the noise σ_N of N (log scale),
    the prior π = P(diffraction shapes the cell) of one channel; and the distribution of π over
    the valid cells, split at the test's Δ_min: where Δ is small the two shapes coincide and
    π stays near ½ whatever N is.

    Parameters
    ----------
    results : DetTest or sequence of DetTest
    channel : {"R", "G", "B"}
        Channel of the σ_N and π maps.
    names : sequence of str, optional
        Row titles; default each result's ``name``.
    path : str or os.PathLike, optional
        Write the figure there as PNG (atomically).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib import colormaps, colors

    if not isinstance(results, list | tuple):
        results = [results]
    if channel not in ("R", "G", "B"):
        raise ValueError(f"channel must be R, G or B, got {channel!r}")
    c = "RGB".index(channel)
    if names is None:
        names = [r.name or f"source {i + 1}" for i, r in enumerate(results)]
    if len(names) != len(results):
        raise ValueError(f"{len(names)} names for {len(results)} results")
    fig = _new_figure(17.0, 3.5 * len(results) + 0.3)
    axes = fig.subplots(len(results), 4, squeeze=False)
    for row, res, name in zip(axes, results, names, strict=True):
        h_edges, d_edges = _cell_edges_deg(res.theta_h, res.theta_d)
        valid = res.valid[..., c]

        def mesh(ax, values, mask, cmap, _h=h_edges, _d=d_edges, **kw):
            data = np.ma.masked_array(values, mask=~mask)
            cm = colormaps[cmap].with_extremes(bad=_MASKED_GREY)
            m = ax.pcolormesh(_d, _h, data, cmap=cm, shading="flat", **kw)
            _degree_axes(ax)
            return m

        m = mesh(row[0], res.delta, res.valid.any(axis=-1), "viridis", vmin=0.0, vmax=1.0)
        fig.colorbar(m, ax=row[0], label="Δ = sin θh sin θd / |t|")
        row[0].set_title(f"{name}: discriminability Δ", fontsize=10)

        sig = np.where(valid, np.maximum(res.sigma_N[..., c], 1e-6), 1.0)
        m = mesh(row[1], sig, valid, "magma", norm=colors.LogNorm(vmin=1e-4, vmax=1.0))
        fig.colorbar(m, ax=row[1], label="σ_N (noise sd of N)")
        row[1].set_title(f"noise of N, {channel}", fontsize=10)

        m = mesh(row[2], res.prior[..., c], valid, "RdBu_r", vmin=0.0, vmax=1.0)
        fig.colorbar(m, ax=row[2], label="π = P(diffraction shapes the cell)")
        row[2].set_title(f"prior π, {channel}", fontsize=10)

        ax = row[3]
        bins = np.linspace(0.0, 1.0, 26)
        low = valid & (res.delta < res.min_discriminability)
        high = valid & ~low
        for sel, label, col in (
            (high, f"Δ ≥ {res.min_discriminability:g}", "C0"),
            (low, f"Δ < {res.min_discriminability:g}", "C1"),
        ):
            counts, _ = np.histogram(res.prior[..., c][sel], bins=bins)
            ax.stairs(
                counts, bins, color=col, linewidth=1.5, label=f"{label} ({int(sel.sum())} cells)"
            )
        ax.set_yscale("symlog", linthresh=10)
        ax.set_xlim(0.0, 1.0)
        ax.set_xlabel("π (1)")
        ax.set_ylabel("valid cells")
        ax.legend(fontsize=8, loc="upper center")
        ax.set_title(f"distribution of π, {channel}", fontsize=10)
    return _finish(fig, path)


def plot_prior_curves(n_s=(0.02, 0.1, 0.3), *, sigma=(0.02, 0.05, 0.1), path=None):
    """The per-cell prior π as a function of N (DESIGN §5), one panel per σ.

    Each curve is the likelihood-ratio prior for one specular reference ``N_S``: diffraction
    says ``N ~ Normal(0, σ²)``, the specular lobe ``N ~ Normal(N_S, σ²)``, base rate ½, so π
    crosses ½ at ``N = N_S / 2`` (dotted) and stays near ½ wherever ``|N_S|`` is small compared
    with σ (cells where the test cannot tell). The paper's hard rule (π high where
    ``|N| < 0.01``) is drawn in grey for comparison.

    Parameters
    ----------
    n_s : sequence of float
        Specular references ``N_S``, one curve each.
    sigma : sequence of float
        Total sds ``sqrt(σ_N² + τ²)``, one panel each.
    path : str or os.PathLike, optional
        Write the figure there as PNG (atomically).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from bayesbrdf.dettest.derivatives import DEFAULT_THRESHOLD, ratio_prior, threshold_prior

    n_s, sigma = list(n_s), list(sigma)
    if not n_s or not sigma:
        raise ValueError("give at least one N_S and one σ")
    span = 1.3 * max(max(abs(v) for v in n_s), 3.0 * max(sigma))
    n = np.linspace(-span, span, 801)
    fig = _new_figure(4.6 * len(sigma), 3.8)
    axes = fig.subplots(1, len(sigma), squeeze=False)[0]
    for ax, s in zip(axes, sigma, strict=True):
        ax.plot(
            n,
            threshold_prior(n, DEFAULT_THRESHOLD),
            color="0.6",
            linewidth=1.0,
            label=f"paper's rule, |N| < {DEFAULT_THRESHOLD:g}",
        )
        for k, v in enumerate(n_s):
            ax.plot(n, ratio_prior(n, v, s), color=f"C{k}", linewidth=1.6, label=f"N_S = {v:g}")
            ax.axvline(0.5 * v, color=f"C{k}", linestyle=":", linewidth=1.0)
        ax.axhline(0.5, color="k", linewidth=0.5)
        ax.set_xlim(-span, span)
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel("N (1)")
        ax.set_ylabel("π (1)")
        ax.set_title(f"prior π(N), σ = {s:g}  (dotted: N = N_S / 2)", fontsize=10)
    axes[0].legend(fontsize=8, loc="center left")
    return _finish(fig, path)


# ---- convergence --------------------------------------------------------------------------------


def plot_trace(run, *, var_names=None, max_walkers: int | None = 16, path=None):
    """Trace and rank plots of a run, coloured by ensemble.

    One row per parameter: left, the walkers' kept draws (after burn-in and thinning),
    coloured by the ensemble they belong to (at most ``max_walkers`` evenly spaced walkers per
    ensemble, so that the traces stay readable); right, the rank plot per ensemble: the histogram of
    the ranks of the ensemble's draws among all draws, relative to the uniform count (flat at 1
    when the ensembles sample the same distribution). Row titles give nested R-hat (over the
    ensembles) and bulk ESS.

    Parameters
    ----------
    run : xarray.DataTree
        A run (:func:`bayesbrdf.inference.results.read_run`).
    var_names : sequence of str, optional
        Parameters to show (default: every scalar posterior variable).
    max_walkers : int or None
        Traces drawn per ensemble (None: all); the rank plots always use every walker.
    path : str or os.PathLike, optional
        Write the figure there as PNG (atomically).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from scipy.stats import rankdata

    from bayesbrdf.inference import diagnostics

    names = _scalar_names(run, var_names)
    ens = _ensembles(run)
    labels = np.unique(ens)
    colours = _ensemble_colours(len(labels))
    post = run["posterior"]
    fig = _new_figure(12.0, 1.9 * len(names) + 0.6)
    axes = fig.subplots(len(names), 2, squeeze=False, width_ratios=(2.2, 1.0))
    for (ax_t, ax_r), name in zip(axes, names, strict=True):
        draws = np.asarray(post[name].values, dtype=float)  # (chain, draw)
        n_chain, n_draw = draws.shape
        steps = np.arange(n_draw)
        for j, e in enumerate(labels):
            rows = draws[ens == e]
            if max_walkers is not None and len(rows) > max_walkers:
                rows = rows[np.linspace(0, len(rows) - 1, max_walkers).round().astype(int)]
            ax_t.plot(steps, rows.T, color=colours[j], linewidth=0.5, alpha=0.35)
        ax_t.set_xlim(0, max(n_draw - 1, 1))
        ax_t.set_xlabel("kept draw (after burn-in, thinned)")
        ax_t.set_ylabel(parameter_label(name), fontsize=9)
        ax_t.ticklabel_format(axis="y", useOffset=False)
        ranks = rankdata(draws.reshape(-1)).reshape(draws.shape)
        n_bins = int(np.clip(n_chain * n_draw // (20 * len(labels)), 5, 30))
        edges = np.linspace(0.5, draws.size + 0.5, n_bins + 1)
        for j, e in enumerate(labels):
            r = ranks[ens == e].reshape(-1)
            counts, _ = np.histogram(r, bins=edges)
            expected = r.size / n_bins
            ax_r.stairs(counts / expected, edges, color=colours[j], linewidth=1.3, baseline=None)
        ax_r.axhline(1.0, color="k", linestyle="--", linewidth=0.8)
        ax_r.set_xlim(edges[0], edges[-1])
        ax_r.set_ylim(bottom=0.0)
        ax_r.set_xlabel("rank among all draws")
        ax_r.set_ylabel("count / uniform")
        nested = diagnostics.nested_rhat(draws, ens) if len(labels) > 1 else float("nan")
        ess = float(diagnostics.ess_bulk(draws))
        ax_t.set_title(f"{name}: nested R̂ {nested:.3f}, bulk ESS {ess:.0f}", fontsize=10)
        ax_r.set_title(f"{name}: ranks per ensemble", fontsize=10)
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=colours[j], linewidth=2.0) for j in range(len(labels))]
    per = int(np.max(np.bincount(ens - ens.min()))) if ens.size else 0
    shown = (
        f" (traces: {max_walkers} of {per} per ensemble)"
        if max_walkers and per > max_walkers
        else ""
    )
    fig.legend(
        handles,
        [f"ensemble {e}" for e in labels],
        loc="outside upper center",
        ncols=min(len(labels), 8),
        fontsize=9,
        title="walkers coloured by ensemble" + shown,
        title_fontsize=9,
    )
    return _finish(fig, path)


# ---- posterior ----------------------------------------------------------------------------------


def plot_marginals(run, *, var_names=None, truths=None, ncols: int = 4, path=None):
    """Marginal posteriors, one panel per parameter, with the 94 % HDI and the truth.

    Each panel is a histogram of the pooled draws (density), the 94 % highest-density
    interval shaded, the posterior mean dashed and, when known, the true value in red.

    Parameters
    ----------
    run : xarray.DataTree
    var_names : sequence of str, optional
        Parameters to show (default: every scalar posterior variable).
    truths : mapping of str to float, optional
        True values by name; default the run's own truth (a synthetic source), ``{}`` for none.
    ncols : int
        Panels per row.
    path : str or os.PathLike, optional
        Write the figure there as PNG (atomically).

    Returns
    -------
    matplotlib.figure.Figure
    """
    import arviz_stats
    from matplotlib.ticker import MaxNLocator

    names = _scalar_names(run, var_names)
    truth = _run_truths(run, truths)
    post = run["posterior"]
    ncols = max(1, min(ncols, len(names)))
    nrows = -(-len(names) // ncols)
    fig = _new_figure(3.4 * ncols, 2.6 * nrows + 0.3)
    axes = np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False).reshape(-1))
    for ax, name in zip(axes, names, strict=False):
        x = np.asarray(post[name].values, dtype=float).reshape(-1)
        lo, hi = (float(v) for v in arviz_stats.hdi(x, prob=0.94))
        ax.hist(x, bins=30, density=True, color="0.55", edgecolor="0.35", linewidth=0.3)
        ax.axvspan(lo, hi, color="C0", alpha=0.18, label="94 % HDI")
        ax.axvline(x.mean(), color="C0", linestyle="--", linewidth=1.0, label="mean")
        title = f"{name}: {x.mean():.4g} ± {x.std():.2g}"
        if name in truth:
            ax.axvline(truth[name], color="C3", linewidth=1.6, label="truth")
            sd = x.std()
            if sd > 0:
                title += f"\ntruth {truth[name]:.4g} ({(x.mean() - truth[name]) / sd:+.1f} sd)"
        ax.set_title(title, fontsize=9)
        ax.set_xlabel(parameter_label(name))
        ax.set_ylabel("posterior density")
        ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4), useOffset=False)
        ax.xaxis.set_major_locator(MaxNLocator(4))
    for ax in axes[len(names) :]:
        ax.set_visible(False)
    axes[0].legend(fontsize=7)
    return _finish(fig, path)


def plot_corner(run, *, var_names=None, truths=None, path=None):
    """Pair plot of the posterior through ``corner``, with the truth when known.

    Parameters
    ----------
    run : xarray.DataTree
    var_names : sequence of str, optional
        Parameters to show (default: the physical ones, without ``sigma0``).
    truths : mapping of str to float, optional
        True values by name; default the run's own truth, ``{}`` for none.
    path : str or os.PathLike, optional
        Write the figure there as PNG (atomically).

    Returns
    -------
    matplotlib.figure.Figure
        K × K axes (the upper triangle hidden), axis labels with units.
    """
    import corner

    if var_names is None:
        var_names = [n for n in _scalar_names(run, None) if n != "sigma0"]
    names = _scalar_names(run, var_names)
    truth = _run_truths(run, truths)
    post = run["posterior"]
    x = np.stack([np.asarray(post[n].values, dtype=float).reshape(-1) for n in names], axis=1)
    k = len(names)
    fig = _new_figure(1.7 * k + 1.0, 1.7 * k + 1.0, dpi=80, layout=None)  # corner lays it out
    truths_list = [truth.get(n) for n in names] if truth else None
    corner.corner(
        x,
        fig=fig,
        labels=[parameter_label(n) for n in names],
        truths=truths_list,
        truth_color="C3",
        show_titles=True,
        title_fmt=".3g",
        title_kwargs={"fontsize": 8},
        label_kwargs={"fontsize": 9},
        quantiles=(0.03, 0.5, 0.97),
        plot_datapoints=True,
        max_n_ticks=3,
        labelpad=0.12,
    )
    from matplotlib.ticker import ScalarFormatter

    for ax in fig.axes:  # plain tick values instead of corner's offset notation
        for axis in (ax.xaxis, ax.yaxis):
            if isinstance(axis.get_major_formatter(), ScalarFormatter):
                axis.get_major_formatter().set_useOffset(False)
    src = ""
    if "source" in run.attrs:
        src = f" — {run.attrs['source']}"
    fig.suptitle(
        f"posterior{src}"
        + ("  (red: truth)" if truths_list else "")
        + "; dashed: 3 %, 50 %, 97 % quantiles",
        fontsize=11,
    )
    return _finish(fig, path)


def plot_ppc(pred, *, path=None):
    """Posterior predictive check over (θh, θd): observed y, posterior-mean model, residual.

    One row per channel: the observed ``log10(ρ̄ + ε)``, the posterior mean of the model's
    ``log10(ρ̄ + ε)`` on the same colour scale, and the standardised residual
    ``z = (y − m) / s`` (natural-log units, ``s² = σ0² + s_noise²``) on a diverging ramp
    from −4 to 4. Cells without an observation are grey.

    Parameters
    ----------
    pred : bayesbrdf.prediction.Predictive
        From :func:`bayesbrdf.prediction.reduced_predictive`.
    path : str or os.PathLike, optional
        Write the figure there as PNG (atomically).

    Returns
    -------
    matplotlib.figure.Figure
        3 × 3 map panels (plus colour bars).
    """
    from matplotlib import colormaps

    h_edges, d_edges = _cell_edges_deg(pred.theta_h, pred.theta_d)
    fig = _new_figure(15.0, 11.0)
    axes = fig.subplots(3, 3, squeeze=False)
    ln10 = np.log(10.0)
    for c, ch in enumerate("RGB"):
        obs = pred.observed[..., c]
        row = axes[c]

        def mesh(ax, values, cmap, _obs=obs, **kw):
            data = np.ma.masked_array(np.where(_obs, values, 0.0), mask=~_obs)
            cm = colormaps[cmap].with_extremes(bad=_MASKED_GREY)
            m = ax.pcolormesh(d_edges, h_edges, data, cmap=cm, shading="flat", **kw)
            _degree_axes(ax)
            return m

        if obs.any():
            y10, m10 = pred.y[..., c][obs] / ln10, pred.m[..., c][obs] / ln10
            lo = float(min(y10.min(), m10.min()))
            hi = float(max(y10.max(), m10.max()))
            z = pred.z[..., c][obs]
            z_rms, z_out = float(np.sqrt(np.mean(z**2))), float(np.mean(np.abs(z) > 3.0))
        else:
            lo, hi, z_rms, z_out = 0.0, 1.0, float("nan"), float("nan")
        for j, (values, what) in enumerate(
            ((pred.y[..., c], "observed y"), (pred.m[..., c], "posterior-mean model m"))
        ):
            m = mesh(row[j], values / ln10, "magma", vmin=lo, vmax=hi)
            fig.colorbar(m, ax=row[j], label="log10(ρ̄ + ε)  (ρ̄ in 1/sr)")
            row[j].set_title(f"{ch}: {what}", fontsize=10)
        m = mesh(row[2], pred.z[..., c], "RdBu_r", vmin=-4.0, vmax=4.0)
        fig.colorbar(m, ax=row[2], label="(y − m) / s", extend="both")
        row[2].set_title(
            f"{ch}: standardised residual (rms {z_rms:.2f}, |z| > 3: {z_out:.1%})", fontsize=10
        )
    fig.suptitle(
        f"posterior predictive check{': ' + pred.name if pred.name else ''} "
        f"({pred.n_draws} posterior draws)",
        fontsize=12,
    )
    return _finish(fig, path)


# ---- rendering ----------------------------------------------------------------------------------


def plot_render(rendering, *, path=None):
    """Lit spheres with titles: one row per light, measured | model | posterior sd.

    Parameters
    ----------
    rendering : bayesbrdf.evaluation.render.Rendering
        From :func:`bayesbrdf.evaluation.render.render_spheres`.
    path : str or os.PathLike, optional
        Write the figure there as PNG (atomically).

    Returns
    -------
    matplotlib.figure.Figure
        One image panel per (light, column).
    """
    images = rendering.images()
    panels = rendering.panels
    n_rows, n_cols = len(rendering.lights), len(panels)
    fig = _new_figure(3.3 * n_cols, 3.4 * n_rows + 0.4)
    fig.set_facecolor("white")
    axes = fig.subplots(n_rows, n_cols, squeeze=False)
    n = rendering.size
    gain = rendering.sd_exposure / rendering.exposure
    titles = {
        "measured": f"measured ({rendering.source})" if rendering.source else "measured",
        "model": f"model: {rendering.model_label}",
        "sd": f"posterior sd ({rendering.n_draws} draws, exposure ×{gain:.3g})",
    }
    for i, (theta, phi) in enumerate(rendering.lights):
        for j, p in enumerate(panels):
            ax = axes[i, j]
            ax.imshow(images[p][i], interpolation="nearest", extent=(-1, 1, -1, 1))
            ax.set_xticks([-1, 0, 1])
            ax.set_yticks([-1, 0, 1])
            ax.tick_params(labelsize=7)
            ax.set_xlabel("x (sphere radii)", fontsize=8)
            ax.set_title(titles[p], fontsize=9)
            if j == 0:
                ax.set_ylabel(f"light θ = {theta:g}°, φ = {phi:g}°\ny (sphere radii)", fontsize=9)
    fig.suptitle(
        f"spheres under a directional light, {n} px; same exposure and sRGB gamma for "
        "measured and model",
        fontsize=10,
    )
    return _finish(fig, path)


# ---- accuracy against time ----------------------------------------------------------------------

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


def plot_accuracy_fronts(rows, *, defaults: Mapping[str, str] | None = None, path=None):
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
    path : str or os.PathLike, optional
        Write the figure there as PNG (atomically).

    Returns
    -------
    matplotlib.figure.Figure
        Three panels.

    Raises
    ------
    ValueError
        For no rows, or rows without ``knob``, ``value`` or ``wall_s``.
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
    fig = _new_figure(18.0, 5.2)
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
            _label_1_2_5(ax.yaxis, subs=(1.0,) if wide else (1.0, 2.0, 5.0))
        if key == "covered":
            ax.set_ylim(-0.03, 1.03)
        ax.set_xlabel("wall time (s, log scale)")
        ax.set_ylabel(label)
        ax.set_title(f"{key} against time, one front per knob", fontsize=10)
        ax.grid(True, which="both", alpha=0.25)
    title = "knob (ringed: default)" if defaults else "knob"
    fullest = max(axes, key=lambda a: len(a.get_lines()))  # the panel with every knob
    fullest.legend(fontsize=8, title=title, title_fontsize=8)
    return _finish(fig, path)


def plot_likelihood_bench(result, *, path=None):
    """The likelihood benchmark's cost per point (``bayesbrdf bench likelihood``).

    Parameters
    ----------
    result : mapping
        The benchmark's JSON (``ns_per_point``, ``ns_per_point_default``, optionally
        ``ns_per_point_numpy`` and ``cpu_ns_per_point``, ``workload``, ``machine``).
    path : str or os.PathLike, optional
        Write the figure there as PNG (atomically).

    Returns
    -------
    matplotlib.figure.Figure
        One panel of horizontal bars.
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
    fig = _new_figure(9.0, 0.6 * len(bars) + 1.8)
    ax = fig.subplots()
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
    _label_1_2_5(ax.xaxis)
    ax.set_xlim(min(values) / 3.0, max(values) * 2.0)
    ax.set_xlabel("ns per point (one model + Gaussian log-likelihood call / walkers × cells × 3)")
    m = result.get("machine", {})
    ax.set_title(
        f"likelihood cost: {wl.get('model', '')}, {wl.get('walkers', '?')} walkers, "
        f"{m.get('threads', '?')} threads, load {m.get('load_average', float('nan')):.1f}",
        fontsize=10,
    )
    return _finish(fig, path)


# ---- wavelength consistency ---------------------------------------------------------------------

_CHANNEL_COLOURS = ("tab:red", "tab:green", "tab:blue")


def plot_wavelength(figures, *, path=None):
    """The 2015 paper's figure 2(a): diffraction-dominated cells against f and against x.

    One row per source. Left: the φd-mean BRDF ρ̄ of the cells where the derivative test finds
    diffraction shaping the channel (π > 0.9, Δ > 0.3) against that channel's frequency
    f_c = x/λ_c, one colour per channel, log-log, with H_λ's diffraction lobe (posterior mean
    and 94 % pointwise HDI, per channel) and the posterior-mean Lambert floor kd_c/π (dotted).
    Right: the same points against x = 2 sin θh cos θd. If S depends on f = x/λ, the channels
    collapse on the left and are shifted along x (by the λ ratios) on the right; if it does not
    depend on λ, they collapse on the right instead.

    Parameters
    ----------
    figures : FigureData or sequence of FigureData
        From :func:`bayesbrdf.wavelength.figure_data` (``WavelengthResult.figure``).
    path : str or os.PathLike, optional
        Write the figure there as PNG (atomically).

    Returns
    -------
    matplotlib.figure.Figure
        Two panels per row.
    """
    if not isinstance(figures, list | tuple):
        figures = [figures]
    fig = _new_figure(13.0, 4.6 * len(figures) + 0.3)
    axes = fig.subplots(len(figures), 2, squeeze=False)
    for (ax_f, ax_x), d in zip(axes, figures, strict=True):
        for c, ch in enumerate("RGB"):
            col = _CHANNEL_COLOURS[c]
            lam_nm = 1000.0 * float(d.wavelengths[c])
            keep = (d.rho[c] > 0) & (d.f[c] > 0)
            label = f"{ch} (λ = {lam_nm:.0f} nm, {int(keep.sum())} cells)"
            for ax, xs in ((ax_f, d.f[c]), (ax_x, d.x[c])):
                ax.scatter(xs[keep], d.rho[c][keep], s=4, color=col, alpha=0.35, lw=0, label=label)
            ax_f.fill_between(d.f_grid, d.lobe_low[c], d.lobe_high[c], color=col, alpha=0.18)
            ax_f.plot(d.f_grid, d.lobe_mean[c], color=col, lw=1.3)
            if np.isfinite(d.floor[c]):
                ax_f.axhline(d.floor[c], color=col, lw=0.9, ls=":")
                ax_f.plot(d.f_grid, d.lobe_mean[c] + d.floor[c], color=col, lw=0.8, ls="--")
        ax_f.plot([], [], color="k", lw=1.3, label="H_λ lobe S(f): mean, 94 % HDI")
        if np.isfinite(d.floor).any():
            ax_f.plot([], [], color="k", lw=0.9, ls=":", label="Lambert floor kd/π")
            ax_f.plot([], [], color="k", lw=0.8, ls="--", label="S(f) + kd/π")
        pts = np.concatenate([r[r > 0] for r in d.rho] + [np.array([1e-3])])
        top = max(float(pts.max()), float(np.nanmax(d.lobe_high)))
        for ax in (ax_f, ax_x):
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_ylim(max(float(pts.min()) * 0.5, 1e-4), top * 2.0)
            ax.set_ylabel("ρ̄ (1/sr, φd mean)")
            ax.grid(True, which="major", alpha=0.25)
            _label_1_2_5(ax.xaxis)  # a short span's minor labels (2×10⁻¹, 3×10⁻¹…) overlap
        ax_f.set_xlim(d.f_grid[0], d.f_grid[-1])
        ax_f.set_xlabel("f = 2 sin θh cos θd / λ_c  (1/µm)")
        ax_x.set_xlabel("x = 2 sin θh cos θd  (1)")
        ax_f.set_title(f"{d.name}: against f (verdict {d.verdict}; {d.n_cells} cells)", fontsize=10)
        ax_x.set_title(f"{d.name}: the same cells against x", fontsize=10)
        ax_f.legend(fontsize=7, loc="lower left", markerscale=3)
    return _finish(fig, path)
