"""Helpers the plot modules share: figures and targets, the (θh, θd) axes, labels, saving.

Nothing here imports matplotlib at module level (``import bayesbrdf.plots`` stays light).
"""

import contextlib
import warnings

import numpy as np

from bayesbrdf.core.atomic import atomic_path

__all__ = ["parameter_label", "save_figure"]

MASKED_GREY = "0.75"
THETA_H_TICKS = (0, 1, 2, 5, 10, 20, 30, 45, 60, 90)
CHANNELS = "RGB"

#: Units of the parameters (DESIGN §2.6), by base name; "" = dimensionless.
_UNITS = {
    "kd": "",
    "alpha": "",
    "ks": "",
    "F0": "",
    "n": "",
    "k": "",
    "eta": "",
    "psd_A": "1/sr",
    "psd_b": "µm",
    "psd_c": "",
    "sigma0": "log units",
    "nu": "",
    "lambda_R_over_G": "",
    "lambda_B_over_G": "",
    "sigma_rms": "µm",
}


def parameter_label(name: str) -> str:
    """Axis label of a parameter with its unit, e.g. ``"psd_b (µm)"``.

    Dimensionless parameters and unknown names are returned as they are.

    Parameters
    ----------
    name : str
        A parameter name of DESIGN §2.6 (``alpha``, ``psd_A_R``, ``sigma0``, ...).

    Returns
    -------
    str
        ``"name (unit)"``, or ``name`` when the parameter has no unit.

    See Also
    --------
    bayesbrdf.plots.plot_trace, bayesbrdf.plots.plot_marginals

    Examples
    --------
    >>> parameter_label("psd_b")
    'psd_b (µm)'
    >>> parameter_label("alpha")
    'alpha'
    """
    base = name
    for suffix in ("_R", "_G", "_B"):
        if name.endswith(suffix) and name[: -len(suffix)] in _UNITS:
            base = name[: -len(suffix)]
    unit = _UNITS.get(base)
    return f"{name} ({unit})" if unit else name


def save_figure(figure, path, *, dpi: float | None = None, close: bool = False) -> None:
    """Write a figure to ``path`` atomically (a kill leaves the old file or none).

    The format follows the file name's suffix (``.png``, ``.pdf``, ``.svg``, ...).

    Parameters
    ----------
    figure : matplotlib.figure.Figure or arviz_plots.PlotCollection
        What a ``plot_*`` function returned (a PlotCollection is saved through its figure).
    path : str or os.PathLike
        The file to write; its folder must exist.
    dpi : float, optional
        Resolution; default the figure's own.
    close : bool
        Afterwards release the figure from pyplot (arviz-plots draws through pyplot; a script
        that draws many figures should close them). Plain Figures need no closing.

    Returns
    -------
    None

    See Also
    --------
    matplotlib.figure.Figure.savefig, arviz_plots.PlotCollection.savefig

    Examples
    --------
    >>> fig = bb.plots.plot_prior_curves()  # doctest: +SKIP
    >>> bb.plots.save_figure(fig, "prior.png", dpi=150)  # doctest: +SKIP
    """
    from pathlib import Path

    fig = figure_of(figure)
    fmt = Path(path).suffix.lstrip(".").lower() or "png"
    if fig.canvas is None or type(fig.canvas).__name__ == "FigureCanvasBase":
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        FigureCanvasAgg(fig)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=fmt, dpi=dpi if dpi is not None else fig.dpi)
    if close:
        _close(fig)


def figure_of(obj):
    """The matplotlib figure of a Figure, SubFigure or PlotCollection/PlotMatrix."""
    viz = getattr(obj, "viz", None)
    if viz is not None:  # arviz-plots PlotCollection / PlotMatrix
        return viz["figure"].item()
    return obj.get_figure(root=True) if hasattr(obj, "get_figure") else obj


def _close(fig) -> None:
    """Release a figure drawn through pyplot (arviz-plots does); no-op for plain Figures."""
    if getattr(fig, "number", None) is not None:  # only pyplot-managed figures have one
        import matplotlib.pyplot as plt

        plt.close(fig)


def new_figure(fig, width: float, height: float):
    """``fig`` itself (a Figure or SubFigure to draw into) or a new pyplot-free Figure."""
    if fig is not None:
        return fig
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), dpi=100, layout="constrained")


def as_tree(run):
    """The DataTree of a :class:`bayesbrdf.Run` (its ``.tree``) or the DataTree itself."""
    return getattr(run, "tree", run)


def as_list(results) -> list:
    return list(results) if isinstance(results, list | tuple) else [results]


def row_names(results, names) -> list[str]:
    if names is None:
        names = [getattr(r, "name", "") or f"source {i + 1}" for i, r in enumerate(results)]
    names = list(names)
    if len(names) != len(results):
        raise ValueError(f"{len(names)} names for {len(results)} results")
    return names


@contextlib.contextmanager
def quiet_arviz():
    """Silence the deprecation warnings arviz-plots 1.x triggers in newer xarray."""
    with warnings.catch_warnings():
        warnings.filterwarnings(
            "ignore", message=r".*to_array is deprecated", category=FutureWarning
        )
        warnings.filterwarnings("ignore", category=DeprecationWarning, module=r"arviz_.*")
        yield


# ---- the (θh, θd) maps -----------------------------------------------------------------------


def cell_edges_deg(theta_h: np.ndarray, theta_d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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


def degree_axes(ax) -> None:
    """θd (x, linear) and θh (y, spaced like the MERL grid: uniform in sqrt θh), in degrees."""
    ax.set_yscale("function", functions=(_sqrt_deg, _sqrt_deg_inverse))
    ax.set_xlim(0, 90)
    ax.set_ylim(0, 90)
    ax.set_yticks(THETA_H_TICKS)
    ax.set_yticklabels([f"{t:g}" for t in THETA_H_TICKS])
    ax.set_xticks([0, 15, 30, 45, 60, 75, 90])
    ax.set_xlabel("θd (degrees)")
    ax.set_ylabel("θh (degrees, √ scale)")


def cell_mesh(ax, theta_h, theta_d, values, mask, cmap: str, **kw):
    """A (θh, θd) map of ``values`` with the cells outside ``mask`` grey; the QuadMesh."""
    from matplotlib import colormaps

    h_edges, d_edges = cell_edges_deg(theta_h, theta_d)
    data = np.ma.masked_array(np.where(mask, values, 0.0), mask=~np.asarray(mask, dtype=bool))
    cm = colormaps[cmap].with_extremes(bad=MASKED_GREY)
    m = ax.pcolormesh(d_edges, h_edges, data, cmap=cm, shading="flat", **kw)
    degree_axes(ax)
    return m


def label_1_2_5(axis, subs: tuple[float, ...] = (1.0, 2.0, 5.0)) -> None:
    """Label a log axis at ``subs`` (1, 2, 5) × 10^k in plain numbers; no minor labels."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    axis.set_major_locator(LogLocator(subs=subs))
    axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    axis.set_minor_formatter(NullFormatter())
