"""Rendered spheres (the 2015 paper's figure 2(b)), labelled: what each holds, light, exposure."""

from bayesbrdf.plots._style import new_figure

__all__ = ["plot_spheres", "sphere_titles"]


def sphere_titles(rendering) -> dict[str, str]:
    """The title of each panel of a rendering, by panel name (``measured``, ``model``, ``sd``).

    Parameters
    ----------
    rendering : bayesbrdf.evaluation.render.Rendering
        From :func:`bayesbrdf.render_spheres`.

    Returns
    -------
    dict of str to str
        One title per entry of ``rendering.panels``.

    See Also
    --------
    plot_spheres

    Examples
    --------
    >>> sphere_titles(rendering)["model"]  # doctest: +SKIP
    'model: posterior mean'
    """
    gain = rendering.sd_exposure / rendering.exposure
    titles = {
        "measured": f"measured ({rendering.source})" if rendering.source else "measured",
        "model": f"model: {rendering.model_label}",
        "sd": f"posterior sd ({rendering.n_draws} draws, exposure ×{gain:.3g})",
    }
    return {p: titles[p] for p in rendering.panels}


def plot_spheres(rendering, *, fig=None):
    """Lit spheres, labelled: one row per light, columns measured | model | posterior sd.

    Each panel is titled with what it holds (the measured source, the model's label, the
    posterior sd with its draws and its exposure gain); each row is labelled with its light
    angles (θ from the view axis, φ from +x) and the figure's title gives the exposure that the
    measured and model spheres share (``1 / the measured 99th percentile``) and the sRGB tone
    curve. Masked MERL bins are black.

    Parameters
    ----------
    rendering : bayesbrdf.evaluation.render.Rendering
        From :func:`bayesbrdf.render_spheres`.
    fig : matplotlib.figure.Figure or matplotlib.figure.SubFigure, optional
        Draw into this figure; default a new one.

    Returns
    -------
    matplotlib.figure.Figure or matplotlib.figure.SubFigure
        One image panel per (light, column), row-major.

    See Also
    --------
    bayesbrdf.render_spheres : renders the spheres.
    sphere_titles : the panel titles alone.

    Examples
    --------
    >>> r = bb.render_spheres(table, spec, theta, lights=[(45, 0), (30, 90)])  # doctest: +SKIP
    >>> bb.plots.plot_spheres(r).savefig("spheres.png")  # doctest: +SKIP
    """
    images = rendering.images()
    panels = rendering.panels
    n_rows, n_cols = len(rendering.lights), len(panels)
    fig = new_figure(fig, 3.3 * n_cols, 3.4 * n_rows + 0.6)
    fig.set_facecolor("white")
    axes = fig.subplots(n_rows, n_cols, squeeze=False)
    titles = sphere_titles(rendering)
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
        f"{rendering.size}-px spheres, one directional light per row\n"
        f"exposure {rendering.exposure:.4g} (measured 99th pct. → 1), sRGB gamma",
        fontsize=10,
    )
    return fig
