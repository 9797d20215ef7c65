"""Figures of the toolkit.

Every function imports matplotlib inside (``import bayesbrdf`` stays light) and draws on a
:class:`matplotlib.figure.Figure` with the Agg canvas, without pyplot: nothing changes the
user's backend or global state. Each returns the figure and, given ``path``, writes a PNG
atomically.
"""

import numpy as np

from bayesbrdf.atomic import atomic_path

__all__ = ["plot_dettest"]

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
