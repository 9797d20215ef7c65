"""The wavelength test's figures: figure 2(a) and the residual map by region.

Figure 2(a) of the 2015 paper: diffraction-dominated cells against f = x/λ and against x. The
residual map: the best hypothesis's standardized residual over (θh, θd), regions outlined.
"""

import numpy as np

from bayesbrdf.plots._style import CHANNELS, as_list, cell_mesh, label_1_2_5, new_figure

__all__ = ["plot_residual_map", "plot_wavelength"]

_CHANNEL_COLOURS = ("tab:red", "tab:green", "tab:blue")


def plot_wavelength(figures, *, fig=None):
    """The 2015 paper's figure 2(a): diffraction-dominated cells against f and against x.

    One row per source. Left: the φd-mean BRDF ρ̄ of the cells where the derivative test finds
    diffraction shaping the channel (DESIGN §4's π and Δ thresholds) against that channel's
    frequency f_c = x/λ_c, one colour per channel, log-log, with H_λ's diffraction lobe
    (posterior mean and 94 % pointwise HDI, per channel) and the posterior-mean Lambert floor
    kd_c/π (dotted).
    Right: the same points against x = 2 sin θh cos θd. If S depends on f = x/λ, the channels
    collapse on the left and are shifted along x (by the λ ratios) on the right; if it does not
    depend on λ, they collapse on the right instead.

    Parameters
    ----------
    figures : FigureData or sequence of FigureData
        From :func:`bayesbrdf.wavelength.figure_data` (``WavelengthResult.figure``).
    fig : matplotlib.figure.Figure or matplotlib.figure.SubFigure, optional
        Draw into this figure; default a new one.

    Returns
    -------
    matplotlib.figure.Figure or matplotlib.figure.SubFigure
        Two panels per source (against f, against x), row-major.

    See Also
    --------
    bayesbrdf.wavelength_test : computes the figure data (``WavelengthResult.figure``).

    Examples
    --------
    >>> result = bb.wavelength_test(table, "lambert+ggx+diffraction")  # doctest: +SKIP
    >>> fig = bb.plots.plot_wavelength(result.figure)  # doctest: +SKIP
    """
    figures = as_list(figures)
    fig = new_figure(fig, 13.0, 4.6 * len(figures) + 0.3)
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
            label_1_2_5(ax.xaxis)  # a short span's minor labels (2×10⁻¹, 3×10⁻¹…) overlap
        ax_f.set_xlim(d.f_grid[0], d.f_grid[-1])
        ax_f.set_xlabel("f = 2 sin θh cos θd / λ_c  (1/µm)")
        ax_x.set_xlabel("x = 2 sin θh cos θd  (1)")
        ax_f.set_title(f"{d.name}: against f (verdict {d.verdict}; {d.n_cells} cells)", fontsize=10)
        ax_x.set_title(f"{d.name}: the same cells against x", fontsize=10)
        ax_f.legend(fontsize=7, loc="lower left", markerscale=3)
    return fig


def plot_residual_map(residual, *, fig=None, z_max: float = 4.0):
    """The best hypothesis's standardized residual over (θh, θd), with the regions outlined.

    One panel per channel: ``z = (y − m) / sqrt(E[σ0²] + s_noise²)`` (m the posterior-mean
    model, :func:`bayesbrdf.residuals.residual_map`) on a diverging ramp from ``-z_max`` to
    ``z_max``, unobserved cells grey. Outlined: the channel's diffraction-shaped cells
    (black contour), the specular peak (θh below the dashed line) and the grazing region (θd
    right of the dotted line). Each title gives the rms of z per region.

    Parameters
    ----------
    residual : bayesbrdf.residuals.ResidualMap
        ``WavelengthResult.residual`` (or any of ``WavelengthResult.residuals``).
    fig : matplotlib.figure.Figure or matplotlib.figure.SubFigure, optional
        Draw into this figure; default a new one.
    z_max : float
        Colour range of z.

    Returns
    -------
    matplotlib.figure.Figure or matplotlib.figure.SubFigure
        Three map panels (R, G, B) and a colour bar.

    See Also
    --------
    bayesbrdf.wavelength_test : computes the map (``WavelengthResult.residual``).

    Examples
    --------
    >>> result = bb.wavelength_test(table, "lambert+ggx")  # doctest: +SKIP
    >>> fig = plot_residual_map(result.residual)  # doctest: +SKIP
    """
    from bayesbrdf.residuals import GRAZING_DEG, SPECULAR_PEAK_DEG

    fig = new_figure(fig, 16.0, 5.2)
    axes = fig.subplots(1, 3, squeeze=False)[0]
    d = residual
    th_deg, td_deg = np.degrees(d.theta_h), np.degrees(d.theta_d)
    mesh = None
    for c, (ax, ch) in enumerate(zip(axes, CHANNELS, strict=True)):
        z = d.z[..., c]
        obs = np.isfinite(z)
        mesh = cell_mesh(ax, d.theta_h, d.theta_d, z, obs, "RdBu_r", vmin=-z_max, vmax=z_max)
        diff = d.regions["diffraction"][..., c]
        if diff.any() and not diff.all():
            ax.contour(td_deg, th_deg, diff.astype(float), levels=[0.5], colors="k",
                       linewidths=0.9)  # fmt: skip
        ax.axhline(SPECULAR_PEAK_DEG, color="k", lw=0.9, ls="--")
        ax.axvline(GRAZING_DEG, color="k", lw=0.9, ls=":")
        parts = []
        for region, short in (("diffraction", "diffr"), ("specular", "peak"),
                              ("grazing", "grazing"), ("rest", "rest")):  # fmt: skip
            rms = d.summary[region][ch]["rms"]
            parts.append(f"{short} {'-' if rms is None else format(rms, '.2f')}")
        ax.set_title(f"{ch}: rms z  " + ", ".join(parts), fontsize=9)
    ax0 = axes[0]
    ax0.plot([], [], color="k", lw=0.9, label="diffraction-shaped cells")
    ax0.plot(
        [], [], color="k", lw=0.9, ls="--", label=f"specular peak: θh < {SPECULAR_PEAK_DEG:g}°"
    )
    ax0.plot([], [], color="k", lw=0.9, ls=":", label=f"grazing: θd > {GRAZING_DEG:g}°")
    ax0.legend(fontsize=7, loc="lower left")
    fig.colorbar(mesh, ax=list(axes), label="(y − m) / sqrt(σ0² + s_noise²)", extend="both")
    fig.suptitle(
        f"{d.name}: standardized residual of {d.hypothesis} (posterior-mean model)", fontsize=11
    )
    return fig
