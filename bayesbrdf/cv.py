"""Blocked K-fold cross-validation of a fit over (θh, θd) cells, through ``arviz_stats.loo_kfold``.

PSIS-LOO approximates leave-one-out from one posterior, and on real materials it fails
(Pareto k > 0.7 at hundreds of observations; issue #20). Exact K-fold refits instead: the
model is fitted again with a fold of cells left out of the likelihood and scores those cells
with the refitted posterior. :func:`kfold` drives ``arviz_stats.loo_kfold`` with
:class:`FoldWrapper`, a ``SamplingWrapper`` whose ``sample`` refits through
:func:`bayesbrdf.fitting.fit_table` (``heldout=`` the fold's cells, ``warm=`` the full-data
fit, so a fold skips the MAP search and starts its ensembles from the full fit's walkers).

Blocks. A smooth misfit of the specular lobe leaves residuals that are correlated over
neighbouring cells, so leaving out single cells (or random cells) would let a model
interpolate its own misfit from the neighbours, and would make the paired standard error too
small (it treats ~20,000 correlated observations as independent). The unit of held-out data is
therefore a *block*: a contiguous rectangle of :data:`BLOCK_SHAPE` = 15 × 15 reduced cells in
(θh index, θd index), all three channels of a cell together. In index space the MERL grid is
already warped where the BRDF changes fast (θh = 90° (i/90)²), so equal index blocks are equal
in how much of a lobe's shape they hold: the six θh bands are 0–2.5°, 2.5–10°, 10–22.5°,
22.5–40°, 40–62.5° and 62.5–90°, i.e. the specular core, its shoulder and the wings; the six θd
bands are 15° each (the θd > 80° cut leaves the last one a third full). 15 cells is wider than
the residual patterns a lobe-shape error makes along either axis, and the 36 blocks are enough
units (≥ 30) for a block-level variance. The group label of each observation (its block) goes
to ``loo_kfold(group_by=)``, which deals whole blocks at random (seeded) into K folds
(default :data:`DEFAULT_K` = 10), so each fold is 3–4 blocks (Roberts et al. 2017).

Standard errors. The ELPD and every paired difference are sums over observations; their
standard errors come from the block sums (:func:`block_paired_difference`):
``se = sqrt(B) · sd(D_b)`` over the B blocks' sums ``D_b``, with the unbiased sd (ddof 1:
B is tens, not thousands), so correlation inside a block does not shrink the SE.

Cost. A fold's refit skips the MAP search (one local polish of the full fit's MAP) and starts
from the full fit's last walkers, which are already draws of a posterior close to the fold's
(a fold leaves out a tenth of the cells). It samples in chunks of ``ceil(fold_steps · n)``
steps, n the full fit's steps (:data:`FOLD_STEPS`, a tenth; at least one convergence-check
chunk), and stops at the first chunk whose nested R-hat is at most :data:`FOLD_MAX_RHAT`, or
after n steps (at most the full fit's cap). Its chains are judged by nested R-hat alone: a
short warm chain has too few draws for the bulk-ESS rule of a full fit, but its ELPD needs only
that the walkers have spread over the fold's posterior. K folds of three hypotheses are 3K
refits against three full fits, so the speed target of issue #20 (K-fold at most 3× PSIS)
holds while a fold mixes within about a fifteenth of a full fit. On a real reconstruction a
tenth was not enough (gold-metallic-paint2: worst fold nested R-hat 1.02–2.3 after a tenth of
the full fits' steps), hence the chunks; a fold that has not mixed after n steps makes the
estimate unreliable (``cv-unreliable``). When the full fit sampled with surrogates, a fold
samples with them from its first step (warm kernels, each tried on the fold's starting walkers
and again at every pilot, :func:`~bayesbrdf.inference.sampling.sample_ensembles`), in chunks of
at least :data:`WARM_MIN_CHUNK` steps. On synthetic:metal-diffraction the full fit's
surrogates accept 0.72–0.82 of a fold's transitions and the fold's nested R-hat is 1.002–1.003
after 100 steps (1.013–1.029 with DE + stretch). On nbrdf:alum-bronze (σ0 0.34 in log ρ) they
pass the trial at step 0 (0.26–0.52) and fail it at step 100 (≤ 0.03): a tenth of the cells
moves that posterior beyond the quadratic, and the fold fits its own. There, 10 warm folds
took 501 s and all mixed (worst nested R-hat 1.019), against 466 s with DE + stretch and one
fold unmixed (1.24), side by side on 1910502. Without surrogates in the full fit, folds take
DE + stretch moves.

References
----------
.. [1] D. R. Roberts et al., "Cross-validation strategies for data with temporal, spatial,
   hierarchical, or phylogenetic structure", Ecography 40(8), 913–929, 2017.
.. [2] A. Vehtari, A. Gelman and J. Gabry, "Practical Bayesian model evaluation using
   leave-one-out cross-validation and WAIC", Statistics and Computing 27, 1413–1432, 2017.
"""

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from bayesbrdf.core.errors import BadInput, WorkFailed
from bayesbrdf.core.table import N_THETA_D, N_THETA_H, BRDFTable
from bayesbrdf.fitting import FitOptions, FitOutput, fit_table
from bayesbrdf.inference.moves import DEFAULT_PILOT

__all__ = [
    "BLOCK_SHAPE",
    "DEFAULT_K",
    "FOLD_MAX_RHAT",
    "FOLD_STEPS",
    "FoldWrapper",
    "KFoldResult",
    "block_labels",
    "block_paired_difference",
    "block_se",
    "check_k",
    "fold_options",
    "kfold",
    "make_wrapper",
    "n_blocks",
    "obs_blocks",
]

#: Block size in reduced cells, (θh rows, θd columns).
BLOCK_SHAPE = (15, 15)
#: Default number of folds.
DEFAULT_K = 10
#: A fold samples in chunks of this share of the full fit's steps (at least one
#: convergence-check chunk), until its chains mix or it has made as many steps as the full fit.
FOLD_STEPS = 0.1
#: The shortest chunk of a fold with warm surrogates (their transitions mix in a few steps).
WARM_MIN_CHUNK = 20
#: A fold's chains count as mixed when their worst nested R-hat is at most this.
FOLD_MAX_RHAT = 1.05


def block_labels(shape: tuple[int, int] = BLOCK_SHAPE) -> np.ndarray:
    """(90, 90) int: the block of each (θh, θd) cell, contiguous rectangles in index space.

    Parameters
    ----------
    shape : tuple of int
        Block size (rows of θh, columns of θd); the last block of an axis is smaller when the
        size does not divide 90.

    Returns
    -------
    numpy.ndarray
        Block label ``(i // rows) · n_cols + j // cols`` of cell (i, j), n_cols the number of
        blocks along θd.

    Raises
    ------
    BadInput
        For a block size outside 1..90.

    Examples
    --------
    >>> lab = block_labels((45, 30))
    >>> lab[0, 0], lab[0, 89], lab[89, 0], lab.max()
    (np.int64(0), np.int64(2), np.int64(3), np.int64(5))
    """
    rows, cols = (int(v) for v in shape)
    if not (1 <= rows <= N_THETA_H and 1 <= cols <= N_THETA_D):
        raise BadInput(f"block shape {shape}: each side must be from 1 to 90 cells")
    n_cols = -(-N_THETA_D // cols)
    i = np.arange(N_THETA_H)[:, None] // rows
    j = np.arange(N_THETA_D)[None, :] // cols
    return (i * n_cols + j).astype(np.int64)


def obs_blocks(obs_cells: np.ndarray, shape: tuple[int, int] = BLOCK_SHAPE) -> np.ndarray:
    """(n_obs,) block label of each observation, from its cell ``(iθh, iθd)``.

    Parameters
    ----------
    obs_cells : numpy.ndarray
        (n_obs, 2) int cell indices (:meth:`bayesbrdf.fitting.FitOutput.obs_cells`).
    shape : tuple of int
        Block size (:func:`block_labels`).
    """
    cells = np.asarray(obs_cells, dtype=int)
    return block_labels(shape)[cells[:, 0], cells[:, 1]]


def n_blocks(cells: np.ndarray, shape: tuple[int, int] = BLOCK_SHAPE) -> int:
    """Number of blocks holding at least one of ``cells`` ((90, 90) bool, e.g. observed cells)."""
    return int(np.unique(block_labels(shape)[np.asarray(cells, dtype=bool)]).size)


def check_k(k: int, blocks: int | None = None) -> None:
    """Refuse a fold count K < 2, or larger than the number of blocks with data.

    Parameters
    ----------
    k : int
        Number of folds.
    blocks : int, optional
        Blocks with data (:func:`n_blocks`); None: the blocks of the whole grid.

    Raises
    ------
    BadInput
        One line naming K and the limit.
    """
    total = int(block_labels().max()) + 1 if blocks is None else int(blocks)
    if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 2:
        raise BadInput(f"k={k!r}: K-fold cross-validation needs at least 2 folds; give k=2 or more")
    if k > total:
        raise BadInput(
            f"k={k}: more folds than the {total} blocks of {BLOCK_SHAPE[0]}x{BLOCK_SHAPE[1]} "
            f"cells with data; give k={total} or fewer"
        )


def _block_sums(values: np.ndarray, groups: np.ndarray) -> np.ndarray:
    _, inverse = np.unique(np.asarray(groups), return_inverse=True)
    return np.bincount(inverse.ravel(), weights=np.asarray(values, dtype=float))


def block_se(elpd_i: np.ndarray, groups: np.ndarray) -> float:
    """Standard error of ``sum(elpd_i)`` from its block sums (module docstring).

    ``sqrt(B) · sd(S_b)``, S_b the sum over block b, sd with ddof 1; 0 for a single block.
    """
    sums = _block_sums(elpd_i, groups)
    if sums.size < 2:
        return 0.0
    return float(math.sqrt(sums.size) * np.std(sums, ddof=1))


def block_paired_difference(
    elpd_a: np.ndarray, elpd_b: np.ndarray, groups: np.ndarray
) -> tuple[float, float]:
    """ELPD difference ``a - b`` and its standard error from block sums.

    Parameters
    ----------
    elpd_a, elpd_b : numpy.ndarray
        (n,) pointwise ELPDs of two models on the same n observations.
    groups : numpy.ndarray
        (n,) block label of each observation (:func:`obs_blocks`).

    Returns
    -------
    tuple of float
        ``(sum(a - b), sqrt(B) · sd(D_b))`` with ``D_b`` the sum of ``a - b`` over block b, B
        the number of blocks, sd with ddof 1. Observations within a block may be correlated
        in any way; blocks are taken as independent.

    Raises
    ------
    ValueError
        For arrays of different shapes, empty arrays or non-finite values.

    Examples
    --------
    >>> a = np.array([1.0, 1.0, 2.0, 2.0]); b = np.zeros(4)
    >>> block_paired_difference(a, b, np.array([0, 0, 1, 1]))  # sums 2 and 4: sd √2, se 2
    (6.0, 2.0)
    """
    a, b = np.asarray(elpd_a, dtype=float), np.asarray(elpd_b, dtype=float)
    g = np.asarray(groups)
    if a.shape != b.shape or a.ndim != 1 or a.size == 0 or g.shape != a.shape:
        raise ValueError(
            f"pointwise ELPDs of shapes {a.shape} and {b.shape} with groups {g.shape} cannot "
            "be paired"
        )
    d = a - b
    if not np.all(np.isfinite(d)):
        raise ValueError("pointwise ELPD differences are not finite")
    return float(d.sum()), block_se(d, g)


def fold_options(
    options: FitOptions, full: FitOutput, fold_steps: float = FOLD_STEPS
) -> FitOptions:
    """The settings of a fold's refit: chunks of a share of the full fit's steps until mixed.

    The chunk is ``ceil(fold_steps · n)`` steps (at least the full fit's chunk, or
    :data:`WARM_MIN_CHUNK` with warm surrogates; at most its cap), n the full fit's steps;
    the fold stops at the first chunk whose nested R-hat is at most :data:`FOLD_MAX_RHAT` (no
    ESS rule) or after ``max(n, chunk)`` steps; no backend or bar. Moves: when the full fit
    ended with surrogates, surrogate moves with those as warm kernels (each tried on the fold's
    starting walkers first; no pilot); otherwise DE + stretch (a fold starts from spread
    walkers, and a pilot would cost more than it saves).

    Parameters
    ----------
    options : FitOptions
        The full fit's settings.
    full : FitOutput
        The full-data fit (its number of steps).
    fold_steps : float
        Share of the full fit's steps per chunk, in (0, 1].
    """
    from bayesbrdf.inference.results import run_info

    if not 0.0 < fold_steps <= 1.0:
        raise BadInput(f"fold_steps={fold_steps!r}: must be in (0, 1]")
    n_full = int(run_info(full.run)["sampling"]["n_steps"])
    warm = any(s is not None for s in full.final_surrogates)
    floor = WARM_MIN_CHUNK if warm else options.chunk
    chunk = min(max(floor, math.ceil(fold_steps * n_full)), options.max_steps)
    max_steps = min(options.max_steps, max(n_full, chunk))
    warm = warm and max_steps > DEFAULT_PILOT
    return replace(
        options, max_steps=max_steps, chunk=chunk, min_ess=1.0, max_nested_rhat=FOLD_MAX_RHAT,
        moves="surrogate" if warm else "de-stretch", backend=None, resume=False, progress=False,
    )  # fmt: skip


def _fold_rhat(fit: FitOutput) -> float:
    from bayesbrdf.inference.results import run_info

    diag = run_info(fit.run)["sampling"].get("diagnostics") or {}
    value = diag.get("max_nested_rhat")
    return float("inf") if value is None else float(value)


class FoldWrapper:
    """A ``arviz_stats.loo.SamplingWrapper`` that refits one model with cells held out.

    Built by :func:`make_wrapper` (the class derives from arviz-stats' ``SamplingWrapper`` at
    run time, so that importing this module loads no arviz). The four methods follow
    ``arviz_stats.loo_kfold``'s contract:

    - ``sel_observations(idx)``: the fold's observation indices (into the full run's
      ``log_likelihood`` ``obs``) to ``(train, test)``, both dicts with ``heldout``, the
      (90, 90) cells of those observations; ``test`` also has ``idx``;
    - ``sample(train)``: :func:`bayesbrdf.fitting.fit_table` with ``heldout`` and
      ``warm=`` the full fit;
    - ``get_inference_data(fit)``: the :class:`~bayesbrdf.fitting.FitOutput` itself;
    - ``log_likelihood__i(test, fit)``: its pointwise log-likelihood at the held-out
      observations, an ``xarray.DataArray`` (chain, draw, obs) in the order of ``idx``.
    """


def make_wrapper(
    table: BRDFTable,
    full: FitOutput,
    options: FitOptions,
    *,
    progress: Callable[[str], None] | None = None,
) -> Any:
    """A :class:`FoldWrapper` (a ``SamplingWrapper``) for ``loo_kfold`` on ``full``'s model.

    Parameters
    ----------
    table : BRDFTable
        The data ``full`` was fitted to.
    full : FitOutput
        The full-data fit (warm start of every fold).
    options : FitOptions
        The folds' settings (:func:`fold_options`).
    progress : callable, optional
        Told each fold's stages, prefixed with ``fold i/K``.
    """
    import xarray as xr
    from arviz_stats.loo import SamplingWrapper

    obs = full.obs_cells()

    class _Wrapper(SamplingWrapper, FoldWrapper):
        def __init__(self) -> None:
            super().__init__(model=full.spec, idata_orig=full.run)
            self.folds: list[dict] = []
            self.test_idx: list[np.ndarray] = []

        def sel_observations(self, idx):
            idx = np.asarray(idx, dtype=int)
            self.test_idx.append(idx)
            cells = np.zeros((N_THETA_H, N_THETA_D), dtype=bool)
            cells[obs[idx, 0], obs[idx, 1]] = True
            pick = cells[obs[:, 0], obs[:, 1]]
            if not np.array_equal(np.flatnonzero(pick), np.sort(idx)):
                raise WorkFailed(
                    "a fold holds part of a cell's observations; folds must be whole cells"
                )
            return {"heldout": cells}, {"heldout": cells, "idx": idx}

        def sample(self, modified_observed_data):
            i = len(self.folds) + 1
            say = None if progress is None else (lambda m: progress(f"fold {i}: {m}"))
            t = time.perf_counter()
            fit = fit_table(
                table, full.spec, options, heldout=modified_observed_data["heldout"], warm=full,
                progress=say,
            )  # fmt: skip
            self.folds.append(
                {
                    "n_cells": int(modified_observed_data["heldout"].sum()),
                    "wall_s": time.perf_counter() - t,
                    "max_nested_rhat": _fold_rhat(fit),
                }
            )
            return fit

        def get_inference_data(self, fitted_model):
            return fitted_model

        def log_likelihood__i(self, excluded_obs, idata__i):
            ll = np.asarray(idata__i.pointwise_log_likelihood(excluded_obs["heldout"]), float)
            idx = excluded_obs["idx"]
            if ll.ndim != 3 or ll.shape[-1] != idx.size:
                raise WorkFailed(
                    f"a fold's log-likelihood has shape {ll.shape}, expected {idx.size} "
                    "held-out observations"
                )
            if not np.all(np.isfinite(ll)):
                raise WorkFailed("a fold's held-out log-likelihood is not finite")
            order = np.argsort(np.argsort(idx))  # the fit returns them in obs order
            return xr.DataArray(ll[..., order], dims=("chain", "draw", "obs"))

    return _Wrapper()


@dataclass
class KFoldResult:
    """What :func:`kfold` returns.

    Attributes
    ----------
    elpd_i : numpy.ndarray
        (n_obs,) K-fold pointwise ELPD, in the full run's observation order.
    elpd, se : float
        Their sum and its block-sum standard error (:func:`block_se`).
    p : float
        Effective number of parameters (``loo_kfold``'s ``p``).
    groups, folds : numpy.ndarray
        (n_obs,) block label and fold (1..K) of each observation.
    k : int
    fold_wall_s : list of float
        Seconds per fold refit.
    fold_max_nested_rhat : list of float
        Worst nested R-hat of each fold's chains.
    reliable : bool
        Every fold's chains mixed (nested R-hat ≤ :data:`FOLD_MAX_RHAT`).
    wall_s : float
    """

    elpd_i: np.ndarray = field(repr=False)
    elpd: float
    se: float
    p: float
    groups: np.ndarray = field(repr=False)
    folds: np.ndarray = field(repr=False)
    k: int
    fold_wall_s: list
    fold_max_nested_rhat: list
    reliable: bool
    wall_s: float

    def to_json(self) -> dict:
        """JSON-ready summary (no pointwise arrays)."""
        return {
            "elpd": float(self.elpd),
            "se": float(self.se),
            "p_kfold": float(self.p),
            "k": int(self.k),
            "n_blocks": int(np.unique(self.groups).size),
            "block_shape": list(BLOCK_SHAPE),
            "fold_wall_s": [float(v) for v in self.fold_wall_s],
            "fold_max_nested_rhat": [
                float(v) if math.isfinite(v) else None for v in self.fold_max_nested_rhat
            ],
            "fold_max_rhat_threshold": FOLD_MAX_RHAT,
            "reliable": bool(self.reliable),
            "n_obs": int(self.elpd_i.size),
            "wall_s": float(self.wall_s),
        }


def kfold(
    table: BRDFTable,
    full: FitOutput,
    options: FitOptions,
    *,
    k: int = DEFAULT_K,
    seed: int | None = None,
    fold_steps: float = FOLD_STEPS,
    progress: Callable[[str], None] | None = None,
) -> KFoldResult:
    """Blocked K-fold cross-validation of a fit with ``arviz_stats.loo_kfold`` (module docs).

    Parameters
    ----------
    table : BRDFTable
        The data ``full`` was fitted to.
    full : FitOutput
        The full-data fit (:func:`bayesbrdf.fitting.fit_table`).
    options : FitOptions
        The full fit's settings (a fold's are :func:`fold_options`).
    k : int
        Number of folds, from 2 to the number of blocks with data.
    seed : int, optional
        Seed of the deal of blocks into folds (default ``options.seed``); the same seed and
        data give the same folds for every model, so that ELPDs pair.
    fold_steps : float
        Share of the full fit's steps per chunk of a fold (:func:`fold_options`).
    progress : callable, optional
        Told each fold's stages.

    Returns
    -------
    KFoldResult

    Raises
    ------
    BadInput
        For a K outside 2..blocks.
    """
    import arviz_stats

    t0 = time.perf_counter()
    obs = full.obs_cells()
    groups = obs_blocks(obs)
    check_k(k, int(np.unique(groups).size))
    wrapper = make_wrapper(table, full, fold_options(options, full, fold_steps), progress=progress)
    seed = options.seed if seed is None else seed
    res = arviz_stats.loo_kfold(
        full.run, wrapper, pointwise=True, k=int(k), group_by=groups, seed=int(seed)
    )
    elpd_i = np.asarray(res.elpd_i.values, dtype=float).ravel()
    if elpd_i.size != groups.size or not np.all(np.isfinite(elpd_i)):
        raise WorkFailed("K-fold pointwise ELPDs are missing or not finite")
    folds = np.zeros(groups.size, dtype=int)
    for i, idx in enumerate(wrapper.test_idx, start=1):
        folds[idx] = i
    rhats = [f["max_nested_rhat"] for f in wrapper.folds]
    return KFoldResult(
        elpd_i=elpd_i,
        elpd=float(elpd_i.sum()),
        se=block_se(elpd_i, groups),
        p=float(res.p),
        groups=groups,
        folds=folds,
        k=int(k),
        fold_wall_s=[f["wall_s"] for f in wrapper.folds],
        fold_max_nested_rhat=rhats,
        reliable=bool(all(r <= FOLD_MAX_RHAT for r in rhats)),
        wall_s=time.perf_counter() - t0,
    )
