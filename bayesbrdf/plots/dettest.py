"""The derivative test's figures: its maps with the prior π that ``fit`` uses, and π itself.

| function | shows |
| --- | --- |
| :func:`plot_dettest` | the 2015 paper's figure 1 per source, with π (what ``fit`` uses) |
| :func:`plot_dettest_prior` | how the per-cell prior behaves: Δ, σ_N, π and π's distribution |
| :func:`plot_prior_curves` | the likelihood-ratio prior π(N) for a few N_S and σ |

Every function returns a :class:`matplotlib.figure.Figure` drawn without pyplot (nothing
changes the user's backend) or draws into the ``fig`` it is given; saving is the caller's
(:func:`bayesbrdf.plots.save_figure` writes atomically).
"""

import numpy as np

from bayesbrdf.plots._style import (
    CHANNELS,
    as_list,
    cell_mesh,
    new_figure,
    row_names,
)

__all__ = ["plot_dettest", "plot_dettest_prior", "plot_prior_curves"]

#: Panels of one source in :func:`plot_dettest`: two rows of four.
DETTEST_LAYOUT = (("brdf", "N_R", "N_G", "N_B"), ("delta", "pi_R", "pi_G", "pi_B"))


def plot_dettest(results, *, names=None, fig=None):
    """The derivative test's maps (the 2015 paper's figure 1), with the prior π ``fit`` uses.

    One block of eight panels per source, over (θd, θh) in degrees with the θh axis spaced
    like the MERL grid (uniform in sqrt θh). Top row: the BRDF ``log10 ρ̄`` (φd mean, green
    channel) and the statistic N of R, G and B on a diverging ramp (symmetric-log, linear
    within ±threshold; the cells with ``|N|`` below the threshold are outlined). Bottom row:
    the discriminability Δ (contours at the test's Δ_min and at 0.3, the ``auto`` rule's
    bound) and, per channel, π = P(diffraction shapes the cell): the per-cell prior that
    :func:`bayesbrdf.fit` gives the dominance prior (and the mixture likelihood). Masked cells
    are grey. Each block's title names the source and the test's settings.

    Parameters
    ----------
    results : DetTest or sequence of DetTest
        One result per source (:func:`bayesbrdf.derivative_test`).
    names : sequence of str, optional
        Block titles; default each result's ``name``.
    fig : matplotlib.figure.Figure or matplotlib.figure.SubFigure, optional
        Draw into this figure (one subfigure per source); default a new figure.

    Returns
    -------
    matplotlib.figure.Figure or matplotlib.figure.SubFigure
        ``fig`` if given, else the new figure. Its ``subfigs`` hold one block per source,
        each with eight map axes (:data:`DETTEST_LAYOUT`, row-major) and their colour bars.

    Raises
    ------
    ValueError
        For as many names as results.

    See Also
    --------
    bayesbrdf.derivative_test : computes the maps.
    plot_dettest_prior : how π depends on Δ and σ_N.

    Examples
    --------
    >>> res = bb.derivative_test(table, name="synthetic:metal-diffraction")  # doctest: +SKIP
    >>> fig = bb.plots.plot_dettest(res)  # doctest: +SKIP
    >>> fig.savefig("dettest.png", dpi=100)  # doctest: +SKIP
    """
    results = as_list(results)
    names = row_names(results, names)
    fig = new_figure(fig, 16.0, 7.4 * len(results))
    blocks = fig.subfigures(len(results), 1, squeeze=False)[:, 0]
    for block, res, name in zip(blocks, results, names, strict=True):
        _dettest_block(block, res, name)
    return fig


def _settings(res) -> str:
    return (
        f"prior {res.prior_kind}, threshold {res.threshold:g}, Δ_min {res.min_discriminability:g}"
    )


def _dettest_block(block, res, name: str) -> None:
    """Draw the eight panels of one source into the subfigure ``block``."""
    from matplotlib import colors

    axes = block.subplots(2, 4)
    th, td = res.theta_h, res.theta_d
    th_deg, td_deg = np.degrees(th), np.degrees(td)
    block.suptitle(f"{name} — derivative test ({_settings(res)})", fontsize=11)

    ax = axes[0, 0]
    m = cell_mesh(ax, th, td, res.log_rho[..., 1] / np.log(10.0), res.measured[..., 1], "magma")
    block.colorbar(m, ax=ax, label="log10(ρ̄ + ε), ρ̄ in 1/sr")
    ax.set_title("BRDF (G, φd mean)", fontsize=10)

    thr = res.threshold
    norm = colors.SymLogNorm(linthresh=thr, linscale=1.0, vmin=-1.0, vmax=1.0, base=10)
    for c, ch in enumerate(CHANNELS):
        ax = axes[0, 1 + c]
        valid = res.valid[..., c]
        m = cell_mesh(ax, th, td, res.N[..., c], valid, "RdBu_r", norm=norm)
        below = (valid & (np.abs(res.N[..., c]) < thr)).astype(float)
        if 0.0 < below.mean() < 1.0:  # a contour needs both sides
            ax.contour(td_deg, th_deg, below, levels=[0.5], colors="k", linewidths=0.6)
        detail = f"|N| < {thr:g}: {below.sum() / valid.sum():.0%}" if valid.any() else "no cell"
        ax.set_title(f"N, {ch} ({detail})", fontsize=10)
        ticks = sorted({-1.0, -0.1, -thr, 0.0, thr, 0.1, 1.0})
        block.colorbar(m, ax=ax, ticks=ticks, label="N (outline: |N| < threshold)")

    ax = axes[1, 0]
    m = cell_mesh(ax, th, td, res.delta, res.valid.any(axis=-1), "viridis", vmin=0.0, vmax=1.0)
    lo, hi = res.delta.min(), res.delta.max()
    levels = sorted(v for v in {res.min_discriminability, 0.3} if lo < v < hi)
    if levels:
        cs = ax.contour(td_deg, th_deg, res.delta, levels=levels, colors="w", linewidths=0.8)
        ax.clabel(cs, fmt="Δ=%.1f", fontsize=7)
    ax.set_title("discriminability Δ", fontsize=10)
    block.colorbar(m, ax=ax, label="Δ = sin θh sin θd / |t|")

    for c, ch in enumerate(CHANNELS):
        ax = axes[1, 1 + c]
        valid = res.valid[..., c]
        m = cell_mesh(ax, th, td, res.prior[..., c], valid, "RdBu_r", vmin=0.0, vmax=1.0)
        high = f"π > 0.9: {np.mean(res.prior[..., c][valid] > 0.9):.0%}" if valid.any() else ""
        ax.set_title(f"π, {ch}: prior fit uses ({high})", fontsize=10)
        block.colorbar(m, ax=ax, label="π = P(diffraction shapes the cell)")


def plot_dettest_prior(results, *, channel: str = "G", names=None, fig=None):
    """How the derivative test's per-cell prior behaves, one row per source.

    Panels over (θd, θh) in degrees: the discriminability Δ, the noise σ_N of N (log scale),
    the prior π = P(diffraction shapes the cell) of one channel; and the distribution of π over
    the valid cells, split at the test's Δ_min: where Δ is small the two shapes coincide and
    π stays near ½ whatever N is.

    Parameters
    ----------
    results : DetTest or sequence of DetTest
        One result per row.
    channel : {"R", "G", "B"}
        Channel of the σ_N and π maps.
    names : sequence of str, optional
        Row titles; default each result's ``name``.
    fig : matplotlib.figure.Figure or matplotlib.figure.SubFigure, optional
        Draw into this figure; default a new one.

    Returns
    -------
    matplotlib.figure.Figure or matplotlib.figure.SubFigure
        Four panels per source (plus colour bars).

    Raises
    ------
    ValueError
        For a channel other than R, G, B, or as many names as results.

    See Also
    --------
    plot_dettest, plot_prior_curves

    Examples
    --------
    >>> fig = bb.plots.plot_dettest_prior(res, channel="R")  # doctest: +SKIP
    """
    from matplotlib import colors

    results = as_list(results)
    if channel not in ("R", "G", "B"):
        raise ValueError(f"channel must be R, G or B, got {channel!r}")
    c = CHANNELS.index(channel)
    names = row_names(results, names)
    fig = new_figure(fig, 17.0, 3.5 * len(results) + 0.3)
    axes = fig.subplots(len(results), 4, squeeze=False)
    for row, res, name in zip(axes, results, names, strict=True):
        th, td = res.theta_h, res.theta_d
        valid = res.valid[..., c]
        m = cell_mesh(
            row[0], th, td, res.delta, res.valid.any(axis=-1), "viridis", vmin=0.0, vmax=1.0
        )
        fig.colorbar(m, ax=row[0], label="Δ = sin θh sin θd / |t|")
        row[0].set_title(f"{name}: discriminability Δ", fontsize=10)

        sig = np.where(valid, np.maximum(res.sigma_N[..., c], 1e-6), 1.0)
        m = cell_mesh(row[1], th, td, sig, valid, "magma", norm=colors.LogNorm(vmin=1e-4, vmax=1.0))
        fig.colorbar(m, ax=row[1], label="σ_N (noise sd of N)")
        row[1].set_title(f"noise of N, {channel}", fontsize=10)

        m = cell_mesh(row[2], th, td, res.prior[..., c], valid, "RdBu_r", vmin=0.0, vmax=1.0)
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
        ax.set_xlabel("π")
        ax.set_ylabel("valid cells")
        ax.legend(fontsize=8, loc="upper center")
        ax.set_title(f"distribution of π, {channel}", fontsize=10)
    return fig


def plot_prior_curves(n_s=(0.02, 0.1, 0.3), *, sigma=(0.02, 0.05, 0.1), fig=None):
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
    fig : matplotlib.figure.Figure or matplotlib.figure.SubFigure, optional
        Draw into this figure; default a new one.

    Returns
    -------
    matplotlib.figure.Figure or matplotlib.figure.SubFigure
        One panel per σ.

    Raises
    ------
    ValueError
        For no N_S or no σ.

    See Also
    --------
    plot_dettest_prior, bayesbrdf.dettest.derivatives.ratio_prior

    Examples
    --------
    >>> fig = bb.plots.plot_prior_curves((0.1, 0.3), sigma=(0.05,))  # doctest: +SKIP
    """
    from bayesbrdf.dettest.derivatives import DEFAULT_THRESHOLD
    from bayesbrdf.dettest.priors import ratio_prior, threshold_prior

    n_s, sigma = list(n_s), list(sigma)
    if not n_s or not sigma:
        raise ValueError("give at least one N_S and one σ")
    span = 1.3 * max(max(abs(v) for v in n_s), 3.0 * max(sigma))
    n = np.linspace(-span, span, 801)
    fig = new_figure(fig, 4.6 * len(sigma), 3.8)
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
        ax.set_xlabel("N")
        ax.set_ylabel("π")
        ax.set_title(f"prior π(N), σ = {s:g}  (dotted: N = N_S / 2)", fontsize=10)
    axes[0].legend(fontsize=8, loc="center left")
    return fig
