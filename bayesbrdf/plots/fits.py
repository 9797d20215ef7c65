"""The figure of ``bench fits``: log-RMSE histograms of the published fits and of our runs."""

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from bayesbrdf.plots._style import new_figure

__all__ = ["plot_fits"]


def _truthy(v: Any) -> bool:
    if isinstance(v, str):
        return v.strip().lower() in ("1", "true", "yes")
    return bool(v)


def plot_fits(rows: Sequence[Mapping[str, Any]], *, bins: int = 20, fig=None):
    """Histograms of log-RMSE per model over the materials, with each model's median.

    One step histogram per ``label`` (published fits first, in row order), on shared bin
    edges; a dashed vertical line at each median. The legend gives each label's median and
    number of materials, and for fitted runs how many of them did not converge (their rows are
    then not posterior results).

    Parameters
    ----------
    rows : sequence of mapping
        Rows of ``fits.csv`` (:data:`bayesbrdf.bench.fits.FITS_COLUMNS`): ``label``,
        ``estimate``, ``log_rmse``, ``converged``, ``material``; strings as read by
        :class:`csv.DictReader` are accepted.
    bins : int
        Number of shared bins.
    fig : matplotlib.figure.Figure or matplotlib.figure.SubFigure, optional
        Draw into this figure; default a new one.

    Returns
    -------
    matplotlib.figure.Figure or matplotlib.figure.SubFigure

    Raises
    ------
    ValueError
        Without rows, or with a log-RMSE that is not a finite number >= 0.

    See Also
    --------
    bayesbrdf.bench.fits.bench_fits : writes the rows (``bayesbrdf bench fits``).

    Examples
    --------
    >>> rows = [{"label": label, "estimate": "published", "log_rmse": v, "converged": "",
    ...          "material": m} for label, v, m in (("ABC", 0.2, "a"), ("ABC", 0.4, "b"))]
    >>> fig = plot_fits(rows)
    >>> len(fig.axes)
    1
    """
    if not rows:
        raise ValueError("plot_fits: no rows")
    labels = list(dict.fromkeys(str(r["label"]) for r in rows))
    labels.sort(key=lambda lab: 0 if _published(rows, lab) else 1)
    values = {}
    for lab in labels:
        v = np.array([float(r["log_rmse"]) for r in rows if str(r["label"]) == lab])
        if not np.all(np.isfinite(v)) or np.any(v < 0):
            raise ValueError(f"plot_fits: log_rmse of {lab!r} must be finite and >= 0")
        values[lab] = v
    allv = np.concatenate(list(values.values()))
    hi = float(allv.max()) if allv.max() > 0 else 1.0
    edges = np.linspace(0.0, hi * 1.02, bins + 1)

    fig = new_figure(fig, 7.0, 5.0)
    ax = fig.add_subplot(1, 1, 1)
    colours = ["0.25", "0.6", "tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple"]
    for k, lab in enumerate(labels):
        v = values[lab]
        colour = colours[k % len(colours)]
        med = float(np.median(v))
        text = f"{lab}: median {med:.3f} ({v.size} materials)"
        if not _published(rows, lab):
            n_bad = sum(
                1 for r in rows if str(r["label"]) == lab and not _truthy(r.get("converged"))
            )
            if n_bad:
                text += f", {n_bad} unconverged"
        ax.hist(v, bins=edges, histtype="step", linewidth=1.6, color=colour, label=text)
        ax.axvline(med, color=colour, linestyle="--", linewidth=1.0)
    ax.set_xlabel("log-RMSE, sqrt(mean((log(ρ + 1e-3) − log(ρ_source + 1e-3))²))")
    ax.set_ylabel("materials")
    ax.set_title("Fits to the MERL neural reconstructions (θi, θo < 80°; dashed: medians)")
    ax.legend(fontsize="small", loc="upper center", bbox_to_anchor=(0.5, -0.14))
    return fig


def _published(rows: Sequence[Mapping[str, Any]], label: str) -> bool:
    return any(str(r["label"]) == label and r.get("estimate") == "published" for r in rows)
