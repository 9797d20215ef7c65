"""The posterior predictive check over (θh, θd): observed, posterior-mean model, residual."""

import numpy as np

from bayesbrdf.plots._style import CHANNELS, as_tree, cell_mesh, new_figure

__all__ = ["plot_ppc"]


def plot_ppc(pred, *, n_draws: int = 32, seed: int = 0, reduced=None, fig=None):
    """Posterior predictive check over (θh, θd): observed y, posterior-mean model, residual.

    One row per channel: the observed ``log10(ρ̄ + ε)``, the posterior mean of the model's
    ``log10(ρ̄ + ε)`` on the same colour scale, and the standardised residual
    ``z = (y − m) / s`` (natural-log units, ``s² = σ0² + s_noise²``) on a diverging ramp
    from −4 to 4, titled with its rms and the share of ``|z| > 3``. Cells without an
    observation are grey.

    Parameters
    ----------
    pred : bayesbrdf.prediction.Predictive, bayesbrdf.Run or xarray.DataTree
        The maps (:func:`bayesbrdf.prediction.reduced_predictive`), or a run to compute them
        from (its data are rebuilt from its provenance unless ``reduced`` is given).
    n_draws : int
        Posterior draws behind the model map, when ``pred`` is a run.
    seed : int
        Seed of the draw selection, when ``pred`` is a run.
    reduced : bayesbrdf.reduction.Reduced, optional
        The reduced data the run was fitted to, when ``pred`` is a run (saves rebuilding them).
    fig : matplotlib.figure.Figure or matplotlib.figure.SubFigure, optional
        Draw into this figure; default a new one.

    Returns
    -------
    matplotlib.figure.Figure or matplotlib.figure.SubFigure
        3 × 3 map panels (rows R, G, B; plus colour bars).

    See Also
    --------
    bayesbrdf.prediction.reduced_predictive : computes the maps from a run.

    Examples
    --------
    >>> fig = bb.plots.plot_ppc(run, n_draws=32)  # doctest: +SKIP
    """
    if not hasattr(pred, "z"):  # a run: compute its predictive maps
        from bayesbrdf.prediction import reduced_predictive

        pred = reduced_predictive(as_tree(pred), reduced, n_draws=n_draws, seed=seed)
    fig = new_figure(fig, 15.0, 11.0)
    axes = fig.subplots(3, 3, squeeze=False)
    ln10 = np.log(10.0)
    th, td = pred.theta_h, pred.theta_d
    for c, ch in enumerate(CHANNELS):
        obs = pred.observed[..., c]
        row = axes[c]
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
            m = cell_mesh(row[j], th, td, values / ln10, obs, "magma", vmin=lo, vmax=hi)
            fig.colorbar(m, ax=row[j], label="log10(ρ̄ + ε), ρ̄ in 1/sr")
            row[j].set_title(f"{ch}: {what}", fontsize=10)
        m = cell_mesh(row[2], th, td, pred.z[..., c], obs, "RdBu_r", vmin=-4.0, vmax=4.0)
        fig.colorbar(m, ax=row[2], label="(y − m) / s", extend="both")
        row[2].set_title(
            f"{ch}: standardised residual (rms {z_rms:.2f}, |z| > 3: {z_out:.1%})", fontsize=10
        )
    fig.suptitle(
        f"posterior predictive check{': ' + pred.name if pred.name else ''} "
        f"({pred.n_draws} posterior draws)",
        fontsize=12,
    )
    return fig
