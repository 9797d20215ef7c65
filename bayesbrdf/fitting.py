"""Fitting a source: reduction → derivative test → plan → MAP → emcee ensembles → run (§6).

:func:`fit_table` is the whole pipeline on one BRDF table; :func:`run_summary` turns a saved
run into the summary the ``fit`` and ``summarize`` commands print (DESIGN §8).
"""

import contextlib
import functools
import hashlib
import json
import math
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from bayesbrdf.core.errors import BadInput
from bayesbrdf.core.table import CHANNELS, N_THETA_D, N_THETA_H, BRDFTable
from bayesbrdf.core.versions import git_commit, package_versions
from bayesbrdf.dettest.derivatives import (
    DetTest,
    auto_includes_diffraction,
    compute_dettest,
    n_diffraction_cells,
)
from bayesbrdf.evaluation.plan import (
    PHI_MODES,
    RawScene,
    ReducedScene,
    check_compilable,
    compile_plan,
)
from bayesbrdf.inference.moves import DEFAULT_PILOT, MOVE_SETS
from bayesbrdf.inference.priors import COORDINATES, PriorSet, default_priors, load_priors
from bayesbrdf.physics.model import ModelSpec
from bayesbrdf.posterior.log_posterior import LIKELIHOODS, DominanceTerm, FitData, LogPosterior
from bayesbrdf.reduction import Reduced, reduce_table, subsample_raw

if TYPE_CHECKING:
    import xarray

__all__ = [
    "AUTO_SURROGATE_STEPS",
    "QUICK",
    "SCENES",
    "FitOptions",
    "FitOutput",
    "Progress",
    "check_options",
    "default_walkers",
    "fit_table",
    "micro_geometry",
    "quick_description",
    "resolve_moves",
    "run_summary",
    "stage",
]

#: A stage reporter: called with one line of text (no trailing newline) as each stage of a fit
#: starts and ends, e.g. ``print`` or ``logging.getLogger("bayesbrdf").info``.
Progress = Callable[[str], None]
#: What the likelihood can see (:attr:`FitOptions.scene`).
SCENES = ("reduced", "raw")


@dataclass(frozen=True)
class FitOptions:
    """Settings of a fit (CLI flags map one to one).

    Attributes
    ----------
    walkers : int or None
        Walkers per ensemble; None: ``max(32, 2P + 2)`` (``2P + 2`` with ``--quick``), P the
        number of sampled parameters (emcee's moves need at least 2P).
    ensembles : int
        Number of independent ensembles (the superchains of nested R-hat).
    max_steps, chunk : int
        Step cap per walker and steps between convergence checks.
    seed : int
        Seed of everything random (MAP candidates, starts, moves).
    likelihood : str
        ``normal``, ``student-t`` or ``mixture``.
    nu : float
        Student-t degrees of freedom.
    det_prior_weight : float
        β of the dominance prior (0 turns it off).
    priors : str or None
        TOML file overriding the default priors.
    phi_mode : str
        φd treatment of the specular lobe: ``tabulated`` (exact, default), ``quadrature``,
        ``all-bins``.
    phi_samples : int
        K for ``phi_mode="quadrature"``.
    n_candidates, n_map_starts : int
        Prior draws screened for MAP starts, and local optimisations run.
    n_map_starts_free : int
        Local optimisations for per-channel lobes (``diffraction-free``), which also get
        block restarts (see :func:`fit_table`).
    backend : str or None
        HDF5 file of the chains (resumable).
    resume : bool
        Continue the chains in ``backend``.
    progress : bool
        Show a progress bar.
    min_ess, max_nested_rhat : float
        The convergence rule.
    scene : str
        What the likelihood sees: ``reduced`` (the φd-reduced grid, DESIGN §6; the default)
        or ``raw``: a random subsample of ``raw_fraction`` of the raw bins (seeded by
        ``seed``, the reduction's θd cut applied), each bin at its own angles, with
        ``y = log(ρ + ε)`` and a σ0-only noise model (raw bins have no replicate variance).
        ``raw`` has no dominance prior (it needs the reduced grid): ``det_prior_weight`` is
        ignored. For the accuracy benchmark's data knob (DESIGN §9).
    raw_fraction : float
        Share of the raw bins for ``scene="raw"``, in (0, 1].
    moves : str
        The sampler's move set: ``auto`` (the default: ``surrogate`` for runs longer than
        :data:`AUTO_SURROGATE_STEPS` steps, ``de-stretch`` for shorter ones;
        :func:`resolve_moves`), ``de-stretch`` (emcee's DE and stretch moves) or
        ``surrogate`` (surrogate transitions after a pilot of plain steps; exact, and several
        times more effective samples per step: :mod:`bayesbrdf.inference.moves`).

    See Also
    --------
    bayesbrdf.fit : Takes these options, or any of them as keywords.
    check_options : Validates them against a model before any data is read.

    Examples
    --------
    >>> from bayesbrdf import FitOptions
    >>> opts = FitOptions(seed=3, max_steps=2000)
    >>> opts.ensembles, opts.moves
    (4, 'auto')
    """

    walkers: int | None = None
    ensembles: int = 4
    max_steps: int = 6000
    chunk: int = 100
    seed: int = 0
    likelihood: str = "normal"
    nu: float = 4.0
    det_prior_weight: float = 1.0
    priors: str | None = None
    phi_mode: str = "tabulated"
    phi_samples: int = 4
    n_candidates: int = 2000
    n_map_starts: int = 4
    n_map_starts_free: int = 16
    backend: str | None = None
    resume: bool = False
    progress: bool = False
    min_ess: float = 400.0
    max_nested_rhat: float = 1.01
    scene: str = "reduced"
    raw_fraction: float = 0.01
    moves: str = "auto"


#: ``--quick``: a short but real run (converged is reported honestly).
QUICK: dict[str, Any] = {
    "walkers": 0,
    "ensembles": 2,
    "max_steps": 200,
    "chunk": 100,
    "n_candidates": 300,
    "n_map_starts": 2,
    "n_map_starts_free": 2,
}


#: ``moves="auto"`` takes the surrogate transitions when ``max_steps`` exceeds this: the pilot,
#: the surrogate's refit one pilot later, and steps to sample after them must fit in the run.
#: Shorter runs (``--quick``'s 200 steps, the wavelength test's quick 60, K-fold refits) take
#: DE + stretch.
AUTO_SURROGATE_STEPS = 2 * DEFAULT_PILOT


def resolve_moves(options: FitOptions) -> FitOptions:
    """``options`` with ``moves="auto"`` replaced by the move set it means for this run.

    ``surrogate`` when ``max_steps`` > :data:`AUTO_SURROGATE_STEPS`, else ``de-stretch``; an
    explicit move set is kept. :func:`fit_table` resolves it first, so a run, its backend and
    its fingerprint record the move set that ran.

    Examples
    --------
    >>> from bayesbrdf.fitting import FitOptions, resolve_moves, with_quick
    >>> resolve_moves(FitOptions()).moves, resolve_moves(with_quick(FitOptions())).moves
    ('surrogate', 'de-stretch')
    """
    if options.moves != "auto":
        return options
    moves = "surrogate" if options.max_steps > AUTO_SURROGATE_STEPS else "de-stretch"
    return replace(options, moves=moves)


def default_walkers(n_parameters: int, walkers: int | None = None) -> int:
    """Walkers per ensemble for ``n_parameters`` sampled parameters (``FitOptions.walkers``).

    None: ``max(32, 2P + 2)``; 0 (the ``QUICK`` setting): ``2P + 2``; otherwise ``walkers``.
    """
    if walkers is None:
        return max(32, 2 * n_parameters + 2)
    if walkers == 0:
        return 2 * n_parameters + 2
    return int(walkers)


_QUICK_LABELS = {
    "n_candidates": "MAP candidates",
    "n_map_starts": "MAP starts",
    "n_map_starts_free": "MAP starts for per-channel lobes",
}


def quick_description() -> str:
    """What :data:`QUICK` sets, in words (for ``--quick``'s help).

    Examples
    --------
    >>> quick_description()  # doctest: +ELLIPSIS
    'walkers 2P+2, ensembles 2, max steps 200, ...'
    """
    parts = []
    for key, value in QUICK.items():
        if key == "walkers" and value == 0:
            parts.append("walkers 2P+2")
        else:
            parts.append(f"{_QUICK_LABELS.get(key, key.replace('_', ' '))} {value}")
    return ", ".join(parts)


@contextlib.contextmanager
def stage(progress: Progress | None, what: str, detail: str = "") -> Iterator[None]:
    """Report a stage of work to ``progress``: a line as it starts and one when it ends.

    Parameters
    ----------
    progress : callable or None
        Called with ``"WHAT DETAIL …"`` at the start and ``"WHAT done in S s"`` at the end
        (not called when the stage raises); None reports nothing.
    what : str
        The stage, e.g. ``"MAP"``.
    detail : str, optional
        Said only at the start, e.g. ``"from 4 starts"``.

    Examples
    --------
    >>> with stage(print, "loading", "synthetic:metal-diffraction"):
    ...     pass  # doctest: +ELLIPSIS
    loading synthetic:metal-diffraction …
    loading done in 0.0 s
    """
    if progress is None:
        yield
        return
    progress(f"{what} {detail} …" if detail else f"{what} …")
    t0 = time.perf_counter()
    yield
    progress(f"{what} done in {time.perf_counter() - t0:.1f} s")


def _bad(option: str, value, reason: str) -> BadInput:
    return BadInput(f"{option}={value!r}: {reason}")


def check_options(options: FitOptions, spec: ModelSpec | None = None) -> None:
    """Check every fit setting that can be checked before any data are read.

    :func:`fit_table` calls this first; call it yourself (the command line does) to refuse
    bad settings before loading a source. Messages name the option as a keyword
    (``max_steps=100``), never a command-line flag.

    Parameters
    ----------
    options : FitOptions
        The settings.
    spec : ModelSpec, optional
        The model: with it, also the walker count against its parameters and the priors file
        against their names (``auto`` counts as including diffraction).

    Raises
    ------
    BadInput
        One line: the option and its value, what is wrong, how to fix it.

    Examples
    --------
    >>> check_options(FitOptions(ensembles=1))  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    bayesbrdf.core.errors.BadInput: ensembles=1: nested R-hat needs at least 2 ensembles; ...
    """
    o = options
    for name in ("ensembles", "max_steps", "chunk", "phi_samples", "n_candidates"):
        value = getattr(o, name)
        low = 2 if name == "ensembles" else 1
        if not isinstance(value, int | np.integer) or isinstance(value, bool) or value < low:
            why = "nested R-hat needs at least 2 ensembles" if low == 2 else "must be >= 1"
            raise _bad(name, value, f"{why}; give {name}={low} or more")
    for name in ("n_map_starts", "n_map_starts_free"):
        value = getattr(o, name)
        if not 1 <= value <= o.n_candidates:
            raise _bad(name, value, f"must be from 1 to n_candidates={o.n_candidates}")
    if not isinstance(o.seed, int | np.integer) or o.seed < 0:
        raise _bad("seed", o.seed, "must be a non-negative integer")
    if o.walkers is not None and o.walkers < 0:
        raise _bad("walkers", o.walkers, "must be >= 1 (or 0 for 2P+2, omitted for the default)")
    if o.likelihood not in LIKELIHOODS:
        raise _bad("likelihood", o.likelihood, f"valid: {', '.join(LIKELIHOODS)}")
    if not (math.isfinite(o.nu) and o.nu > 0):
        raise _bad("nu", o.nu, "Student-t degrees of freedom must be a finite number > 0")
    if not (math.isfinite(o.det_prior_weight) and o.det_prior_weight >= 0):
        raise _bad("det_prior_weight", o.det_prior_weight, "must be a finite number >= 0 (0: off)")
    if o.phi_mode not in PHI_MODES:
        raise _bad("phi_mode", o.phi_mode, f"valid: {', '.join(PHI_MODES)}")
    if o.scene not in SCENES:
        raise _bad("scene", o.scene, f"valid: {', '.join(SCENES)}")
    if not 0.0 < o.raw_fraction <= 1.0:
        raise _bad("raw_fraction", o.raw_fraction, "must be in (0, 1]")
    if not o.min_ess > 0 or not o.max_nested_rhat > 1.0:
        raise BadInput(
            f"min_ess={o.min_ess!r}, max_nested_rhat={o.max_nested_rhat!r}: the convergence "
            "rule needs min_ess > 0 and max_nested_rhat > 1"
        )
    if o.moves not in ("auto", *MOVE_SETS):
        raise _bad("moves", o.moves, f"valid: auto, {', '.join(MOVE_SETS)}")
    if o.moves == "surrogate" and o.max_steps <= DEFAULT_PILOT:
        raise BadInput(
            f"moves='surrogate' needs more steps than its pilot of {DEFAULT_PILOT}; this fit "
            f"has max_steps={o.max_steps}: raise max_steps or use moves='de-stretch'"
        )
    if o.resume and not o.backend:
        raise BadInput("resume=True needs backend=CHAINS.h5 (the chains of the run to continue)")
    if o.backend:
        backend = Path(o.backend)
        if o.resume and not backend.is_file():
            raise BadInput(
                f"backend={str(backend)!r} does not exist, so there is nothing to resume; "
                "run without resume=True to start it"
            )
        if not o.resume and not backend.parent.is_dir():
            raise BadInput(
                f"backend={str(backend)!r}: directory {backend.parent} does not exist; "
                "create it first"
            )
        if backend.is_dir():
            raise BadInput(
                f"backend={str(backend)!r} is a directory; give a file such as chains.h5"
            )
    if o.priors is not None and not Path(o.priors).is_file():
        what = "is a directory" if Path(o.priors).is_dir() else "does not exist"
        raise BadInput(f"priors={str(o.priors)!r}: {what}; give the path of a TOML file")
    if spec is None:
        return
    check_compilable(spec)
    full = spec.resolve_auto(True)
    names = (*full.parameter_names, "sigma0")
    n_min = 2 * len(names)
    if o.walkers not in (None, 0) and o.walkers < n_min:
        raise _bad(
            "walkers",
            o.walkers,
            f"emcee's moves need at least 2P = {n_min} walkers per ensemble for the P = "
            f"{len(names)} parameters of {full.name}; give walkers={n_min} or more "
            f"(default {default_walkers(len(names))})",
        )
    if o.priors is not None:
        _priors(names, full, o.priors)


@dataclass
class FitOutput:
    """What :func:`fit_table` returns.

    Attributes
    ----------
    run : xarray.DataTree
        The posterior run (:func:`bayesbrdf.inference.results.build_run`).
    spec : ModelSpec
        The fitted model (``auto`` resolved).
    dettest : DetTest
        The derivative test of the data.
    reduced : Reduced
        The φd-reduced data.
    map_s, wall_s : float
        Seconds spent in the MAP search and in the whole fit.
    heldout : numpy.ndarray or None
        (90, 90) bool, the (θh, θd) cells left out of the likelihood (``fit_table(heldout=)``).
    map_z : numpy.ndarray or None
        (P,) the MAP in sampler coordinates.
    final_walkers : numpy.ndarray or None
        (K, W, P) the ensembles' last walkers in sampler coordinates: a warm start for a refit.
    final_surrogates : tuple
        The surrogate each ensemble sampled with at the end (``moves="surrogate"``; None for
        plain steps; empty for other moves): a refit's warm kernels.
    """

    run: "xarray.DataTree"
    spec: ModelSpec
    dettest: DetTest
    reduced: Reduced
    map_s: float
    wall_s: float
    heldout: np.ndarray | None = None
    map_z: np.ndarray | None = None
    final_walkers: np.ndarray | None = None
    final_surrogates: tuple = ()
    _scoring: LogPosterior | None = field(default=None, repr=False)
    _obs: np.ndarray | None = field(default=None, repr=False)

    def obs_cells(self) -> np.ndarray:
        """(n_obs, 2) int cell indices (iθh, iθd) of every observation of the full data.

        The observations are the scene's (point, channel) pairs with data, in C order: the
        order of the run's ``log_likelihood`` when nothing is held out.
        """
        if self._obs is None:
            raise BadInput("this fit keeps no observation index (it was not made by fit_table)")
        return self._obs[:, :2].copy()

    def pointwise_log_likelihood(self, cells: np.ndarray) -> np.ndarray:
        """Pointwise log-likelihood of the posterior at the observations of some cells.

        For cross-validation: score the cells a fit held out (``fit_table(heldout=)``) with its
        posterior draws (the same draws as the run's ``log_likelihood`` group).

        Parameters
        ----------
        cells : numpy.ndarray
            (90, 90) bool over (θh, θd) cells.

        Returns
        -------
        numpy.ndarray
            (1, draws, n) for the n observations of those cells, in the order of
            :meth:`obs_cells` restricted to them.
        """
        from bayesbrdf.inference.results import MAX_LOO_DRAWS, thinned_indices

        if self._scoring is None or self._obs is None:
            raise BadInput("this fit cannot score observations (it was not made by fit_table)")
        cells = _cell_mask(cells, "cells")
        post = self.run["posterior"]
        names = self._scoring.priors.names
        x = np.stack([np.asarray(post[n].values, dtype=float) for n in names], axis=-1)
        flat = x.reshape(-1, len(names))
        flat = flat[thinned_indices(flat.shape[0], MAX_LOO_DRAWS)]
        point, channel = self._obs[:, 2], self._obs[:, 3]
        pick = cells[self._obs[:, 0], self._obs[:, 1]]
        ll = self._scoring.pointwise(flat)[:, point[pick], channel[pick]]
        return ll[None]


def _fingerprint(
    table: BRDFTable, spec: ModelSpec, options: FitOptions, heldout: np.ndarray | None = None
) -> dict[str, str]:
    """What a fit's chains are of: the data, the model, the priors and the likelihood.

    Stored in a sampling backend and required equal to resume it, so that chains of another
    source or model are never continued as this fit's.
    """
    data = hashlib.sha256(np.ascontiguousarray(table.values).tobytes())
    data.update(np.ascontiguousarray(table.mask).tobytes())
    data.update(table.convention.encode())
    priors = "default"
    if options.priors:
        priors = hashlib.sha256(Path(options.priors).read_bytes()).hexdigest()
    posterior = {
        k: getattr(options, k)
        for k in ("likelihood", "nu", "det_prior_weight", "phi_mode", "phi_samples", "scene")
    }
    if options.scene == "raw":
        posterior["raw_fraction"] = options.raw_fraction
    if heldout is not None:
        posterior["heldout_sha256"] = hashlib.sha256(np.packbits(heldout).tobytes()).hexdigest()
    return {
        "source": table.name,
        "data_sha256": data.hexdigest(),
        "model": json.dumps(spec.to_dict(), sort_keys=True),
        "priors_sha256": priors,
        "coordinates": COORDINATES,
        "posterior": json.dumps(posterior, sort_keys=True),
    }


def _check_channels(reduced: Reduced, name: str) -> None:
    empty = [c for i, c in enumerate(CHANNELS) if not reduced.valid[..., i].any()]
    if empty:
        raise BadInput(
            f"{name}: channel(s) {', '.join(empty)} have no valid sample; "
            "a fit needs every channel (check the file with 'bayesbrdf info')"
        )


def _priors(names: tuple[str, ...], spec: ModelSpec, path: str | None) -> PriorSet:
    rr = spec.diffraction == "rayleigh-rice"
    scale = spec.ndf_prior_scale
    if path:
        return load_priors(path, names, rayleigh_rice=rr, ndf_prior_scale=scale)
    return default_priors(names, rayleigh_rice=rr, ndf_prior_scale=scale)


def fit_table(
    table: BRDFTable,
    spec: ModelSpec,
    options: FitOptions = FitOptions(),
    *,
    starts: Sequence[Mapping[str, float]] = (),
    progress: Progress | None = None,
    heldout: np.ndarray | None = None,
    warm: FitOutput | None = None,
) -> FitOutput:
    """Fit ``spec`` to a BRDF table; return the posterior run and what it was built from.

    Parameters
    ----------
    table : BRDFTable
        The data.
    spec : ModelSpec
        The model.
    options : FitOptions, optional
        Sampling settings; checked first with :func:`check_options`.
    starts : sequence of mapping, optional
        Extra MAP candidates in natural units (every sampled name, ``sigma0`` included),
        screened with the prior draws; e.g. the MAP of a nested model mapped into this one's
        parameters. Values on or beyond a prior's bounds are moved just inside.
    progress : callable, optional
        Told each stage as it starts and ends (derivative test, MAP, sampling, run): see
        :func:`stage`; without the sampler's bar (``options.progress``), also each
        convergence check (``"sampling: step 400 of 6000, ..."``).
    heldout : numpy.ndarray, optional
        (90, 90) bool over (θh, θd) cells: cells left out of the likelihood, e.g. a fold of
        cross-validation (:meth:`FitOutput.pointwise_log_likelihood` scores them afterwards).
        The derivative test still sees every cell (its dominance term uses the kept cells).
    warm : FitOutput, optional
        A fit of the same source and model (e.g. on all cells) to start from: its MAP is
        polished by one local optimisation instead of the MAP search, and its last walkers
        start the ensembles (same ensembles and walkers). Not with ``options.resume``.

    Returns
    -------
    FitOutput

    Raises
    ------
    BadInput
        A bad setting, an empty channel, a model the data cannot constrain, a bad priors file,
        a backend to resume that another fit wrote, a warm start of another model.
    """
    from bayesbrdf.inference import sampling

    t0 = time.perf_counter()
    name = table.name
    check_options(options, spec)
    options = resolve_moves(options)
    if heldout is not None:
        heldout = _cell_mask(heldout, "heldout")
    if warm is not None and options.resume:
        raise BadInput("warm= and resume=True exclude each other: the chains carry the start")
    fingerprint = _fingerprint(table, spec, options, heldout) if options.backend else None
    if options.resume and fingerprint is not None:
        sampling.check_resumable(str(options.backend), fingerprint)  # before any work
    with stage(progress, "derivative test", f"on {name}"):
        reduced = reduce_table(table)
        _check_channels(reduced, name)
        det = compute_dettest(reduced)
    spec = spec.resolve_auto(auto_includes_diffraction(det))
    if options.scene == "raw":
        scene, data, (ih, id_) = _raw_scene(table, reduced, options)
    elif options.scene == "reduced":
        scene = ReducedScene(reduced, phi_mode=options.phi_mode, K=options.phi_samples)
        data = FitData.from_scene(reduced, scene)
        ih, id_ = scene.cells[:, 0], scene.cells[:, 1]
    else:  # check_options refused it already
        raise BadInput(f"scene={options.scene!r}: valid: {', '.join(SCENES)}")
    if warm is not None and warm.spec != spec:
        raise BadInput(f"warm start is a fit of {warm.spec.name}, this fit is of {spec.name}")
    plan = compile_plan(spec, scene, eps=reduced.eps)
    names = (*plan.parameter_names, "sigma0")
    priors = _priors(names, spec, options.priors)
    walkers = default_walkers(len(names), options.walkers)
    shape = (options.ensembles, walkers, len(names))
    record = None
    if options.resume:  # the sampler's settings too, and the stored MAP: before the MAP search
        settings = sampling.resume_settings(
            seed=options.seed, shape=shape, moves=options.moves, pilot=DEFAULT_PILOT
        )
        sampling.check_resumable(str(options.backend), fingerprint or {}, settings=settings)
        record = sampling.read_start_record(str(options.backend))
    warm_walkers = None if warm is None else warm.final_walkers
    if warm is not None and (warm_walkers is None or warm_walkers.shape != shape):
        got = None if warm_walkers is None else warm_walkers.shape
        raise BadInput(f"warm start has walkers of shape {got}; this fit needs {shape}")
    full_data = data
    if heldout is not None:
        data = replace(data, mask=data.mask & ~heldout[ih, id_][:, None])
    if data.n_obs < 10 * len(names):
        raise BadInput(
            f"{name}: only {data.n_obs} valid observations for {len(names)} parameters of "
            f"{spec.name}; the data cannot constrain this model"
        )
    if spec.diffraction is not None and not det.valid.any():
        raise BadInput(
            f"{name}: the derivative test has no valid cell, so a diffraction lobe "
            f"({spec.diffraction}) cannot be constrained; drop it from the model"
        )
    dominance = None
    if options.det_prior_weight > 0 and spec.diffraction is not None and options.scene != "raw":
        kept = det if heldout is None else replace(det, valid=det.valid & ~heldout[..., None])
        dominance = DominanceTerm(kept, scene, eps=reduced.eps)
    post = LogPosterior(
        plan,
        priors,
        data,
        likelihood=options.likelihood,
        nu=options.nu,
        dominance=dominance,
        beta=options.det_prior_weight,
        mixture_prior=det.prior[ih, id_] if options.likelihood == "mixture" else None,
    )

    from bayesbrdf.inference.start import MapResult, ensemble_starts, find_map

    # The MAP search uses the likelihood alone (leaving the dominance term out halves its
    # cost); the optimum is then polished on the whole posterior, where the Laplace starts are
    # made. The dominance term can be steep where the likelihood is flat: on synthetic:plastic
    # (a weak lobe) starts made without it lay 1700 nats below the posterior's bulk, and the
    # walkers climbed for 500-800 steps before a surrogate could be fitted.
    post_map = replace_dominance(post, None)
    rng = np.random.default_rng(np.random.SeedSequence([options.seed, 1]))
    bounds, logit = priors.sampler_bounds(), priors.logit_columns()
    t_map = time.perf_counter()
    if record is not None:  # resuming: the chains carry on, the MAP is the one stored with them
        best = MapResult(
            z=record["map_z"],
            log_post=float(record["map_log_post"]),
            optima=record["map_z"][None],
            optima_log_post=np.array([float(record["map_log_post"])]),
            n_evaluations=0,
        )
        walker_starts = record["walker_starts"]
        if progress is not None:
            progress(f"MAP: skipped, resuming the chains in {options.backend}")
    elif warm is not None and warm.map_z is not None and warm_walkers is not None:
        with stage(progress, "MAP", f"of {spec.name}: polishing the warm start's MAP"):
            best = find_map(post_map, warm.map_z[None], bounds=bounds, n_starts=1, interval=logit)
        walker_starts = _warm_walkers(post_map, warm_walkers, best.z)
    else:
        draws = priors.sample(rng, options.n_candidates)
        if spec.specular == "tabulated":  # random-walk splines alone make the search wander
            seed = _tabulated_start(spec, names, scene, data, reduced, options, progress)
            starts = [*starts, seed]
            draws = np.vstack([_tabulated_candidates(spec, names, draws), draws])
        candidates = priors.to_unconstrained(draws)
        if starts:
            candidates = np.vstack([_start_candidates(starts, names, priors), candidates])
        guided = _guided_start(det.reference, spec, names, draws)
        if guided is not None:  # always started, whatever its value (see _guided_start)
            candidates = np.vstack([_start_candidates([guided], names, priors), candidates])
        free = spec.diffraction == "diffraction-free"
        n_starts = options.n_map_starts_free if free else options.n_map_starts
        # Per-channel lobes (H_free of the wavelength test) make the posterior multi-modal
        # channel by channel: an optimum can lack one channel's lobe. On
        # wavelength-inconsistent at noise 0.1, seeds 0-6, 4 starts reach the mode for 3 seeds,
        # 4 starts with block restarts (one channel at a time) for 5, 16 starts for 4, 16 with
        # block restarts for all 7.
        with stage(
            progress,
            "MAP",
            f"of {spec.name}: {n_starts} starts from {len(candidates)} candidates"
            + (" and one from the derivative test's specular fit" if guided is not None else ""),
        ):
            best = find_map(
                post_map,
                candidates,
                bounds=bounds,
                n_starts=n_starts,
                required=int(guided is not None),
                blocks=_channel_blocks(names) if free else (),
                interval=logit,
            )
        if dominance is not None:
            with stage(progress, "MAP", "polished with the dominance term"):
                best = _polish(post, best, bounds)
        walker_starts = ensemble_starts(
            post, best, n_ensembles=options.ensembles, n_walkers=walkers, bounds=bounds, rng=rng
        )
    map_s = time.perf_counter() - t_map
    sampling_stage = stage(
        progress,
        "sampling",
        f"{options.ensembles} ensembles x {walkers} walkers, up to {options.max_steps} steps "
        f"({options.moves} moves)",
    )
    with sampling_stage:
        result = sampling.sample_ensembles(
            post,
            walker_starts,
            seed=options.seed,
            max_steps=options.max_steps,
            chunk=options.chunk,
            min_ess=options.min_ess,
            max_nested_rhat=options.max_nested_rhat,
            backend=options.backend,
            resume=options.resume,
            progress=options.progress,
            report=progress,
            names=names,
            moves=options.moves,
            pilot=DEFAULT_PILOT,
            noise=_noise_hint(priors, data),
            bounds=bounds,
            fingerprint=fingerprint,
            start_record={
                "map_z": best.z,
                "map_log_post": np.asarray(best.log_post),
                "walker_starts": walker_starts,
            },
            redraw=functools.partial(_redraw, post, walkers=walkers, bounds=bounds),
            surrogates=_warm_surrogates(warm, options),
        )
    with stage(progress, "building the run", "(pointwise log likelihood for LOO)"):
        run = _assemble(
            table,
            spec,
            options,
            reduced,
            det,
            scene,
            data,
            post,
            priors,
            names,
            best,
            result,
            rng=rng,
            map_s=map_s,
            t0=t0,
            cells=(ih, id_),
        )
    wall = time.perf_counter() - t0
    point, channel = np.nonzero(full_data.mask)
    return FitOutput(
        run=run,
        spec=spec,
        dettest=det,
        reduced=reduced,
        map_s=map_s,
        wall_s=wall,
        heldout=heldout,
        map_z=best.z,
        final_walkers=result.chains[:, -1].reshape(shape),
        final_surrogates=result.surrogates,
        _scoring=LogPosterior(
            plan,
            priors,
            full_data,
            likelihood=options.likelihood,
            nu=options.nu,
            mixture_prior=post.mixture_prior,
        ),  # fmt: skip
        _obs=np.column_stack([ih[point], id_[point], point, channel]),
    )


def _tabulated_candidates(spec: ModelSpec, names, draws: np.ndarray) -> np.ndarray:
    """Prior draws with GGX-shaped splines in place of their random-walk coefficients."""
    from bayesbrdf.physics.tabulated import tabulated_candidates

    few = draws[: max(1, len(draws) // 10)]
    return tabulated_candidates(spec.ndf_coefficient_names, names, few)


def _tabulated_start(spec, names, scene, data, reduced, options, progress) -> dict[str, float]:
    """The MAP of the same model with a GGX lobe, mapped to the tabulated NDF's ``names``.

    A tabulated NDF's MAP search started from prior draws alone lands in poor optima (a
    measured case: psd_A 0.003 for a truth of 5); started from a GGX fit's MAP it recovers the
    truth. The GGX search uses the default priors and no dominance term.
    """
    from bayesbrdf.inference.start import find_map
    from bayesbrdf.physics.tabulated import tabulated_from_ggx

    ggx = replace(spec, effects=tuple("ggx" if e == "tabulated" else e for e in spec.effects))
    plan = compile_plan(ggx, scene, eps=reduced.eps)
    ggx_names = (*plan.parameter_names, "sigma0")
    priors = _priors(ggx_names, ggx, None)
    post = LogPosterior(plan, priors, data, likelihood=options.likelihood, nu=options.nu)
    rng = np.random.default_rng(np.random.SeedSequence([options.seed, 2]))
    candidates = priors.to_unconstrained(priors.sample(rng, options.n_candidates))
    with stage(progress, "MAP", f"of {ggx.name}, to start the tabulated NDF's search"):
        best = find_map(
            post,
            candidates,
            bounds=priors.sampler_bounds(),
            n_starts=options.n_map_starts,
            interval=priors.logit_columns(),
        )
    x = priors.from_unconstrained(best.z[None])[0]
    mapped = dict(zip(ggx_names, map(float, x), strict=True))
    return tabulated_from_ggx(spec.ndf_coefficient_names, names, mapped)


def _cell_mask(cells, name: str) -> np.ndarray:
    """A (θh, θd) cell mask checked: (90, 90) bool."""
    a = np.asarray(cells)
    if a.shape != (N_THETA_H, N_THETA_D) or a.dtype != bool:
        raise BadInput(
            f"{name} must be a ({N_THETA_H}, {N_THETA_D}) boolean mask over (theta_h, theta_d) "
            f"cells, got {a.dtype} of shape {a.shape}"
        )
    return a


def _warm_walkers(post, walkers: np.ndarray, z_map: np.ndarray) -> np.ndarray:
    """A warm start's walkers; any without a finite log posterior here moves next to the MAP."""
    k, w, p = walkers.shape
    flat = np.array(walkers, dtype=float).reshape(-1, p)
    bad = ~np.isfinite(post(flat))
    if bad.any():  # a tiny ball, so that the ensemble's moves stay non-degenerate
        rng = np.random.default_rng(0)
        flat[bad] = z_map + 1e-6 * rng.standard_normal((int(bad.sum()), p))
    return flat.reshape(k, w, p)


def _warm_surrogates(warm: "FitOutput | None", options: FitOptions) -> tuple | None:
    """A warm start's surrogates, for a refit with surrogate moves and no backend; else None."""
    if warm is None or options.moves != "surrogate" or options.backend is not None:
        return None
    return warm.final_surrogates if any(s is not None for s in warm.final_surrogates) else None


def _redraw(post, z, n: int, rng: np.random.Generator, *, walkers: int, bounds) -> np.ndarray:
    """Walkers of ``n`` restarted ensembles: the start distribution at the mode nearest ``z``.

    ``z`` (the best draw of the run's best ensemble) is polished into its mode as the MAP is,
    and the ensembles are drawn around it as at the start
    (:func:`~bayesbrdf.inference.start.ensemble_starts`; :mod:`bayesbrdf.inference.restarts`).
    """
    from bayesbrdf.inference.start import ensemble_starts

    mode = _polish_point(post, z, bounds)
    return ensemble_starts(post, mode, n_ensembles=n, n_walkers=walkers, bounds=bounds, rng=rng)


def _assemble(
    table,
    spec,
    options,
    reduced,
    det,
    scene,
    data,
    post,
    priors,
    names,
    best,
    result,
    *,
    rng,
    map_s,
    t0,
    cells,
):
    """The run's DataTree: draws, data, pointwise log likelihood, provenance."""
    from bayesbrdf.inference.results import build_run

    name = table.name
    ih, id_ = cells
    obs = data.mask
    map_x = priors.from_unconstrained(best.z[None])[0]
    flat_draws = priors.from_unconstrained(result.chains.reshape(-1, len(names)))
    dom = _dominance_summary(post, det, scene, flat_draws, rng)
    wall = time.perf_counter() - t0
    attrs = {
        "source": table.provenance.get("source", name),
        "provenance": {k: v for k, v in table.provenance.items() if k != "truth"},
        "truth": table.provenance.get("truth"),
        "model": spec.to_dict(),
        "priors": priors.to_dict(),
        "likelihood": options.likelihood,
        "options": asdict(options),
        "seed": options.seed,
        "versions": package_versions(
            ("numpy", "scipy", "emcee", "arviz-base", "arviz-stats", "numba", "xarray")
        )
        | {"commit": git_commit(short=True)},
        "timings": {"map_s": map_s, "sampling_s": result.wall_s, "wall_s": wall},
        "map": dict(zip(names, map(float, map_x), strict=True)),
        "dettest": det.to_json(),
        "dominance": dom,
        "eps": reduced.eps,
    }
    return build_run(
        result,
        names=names,
        to_natural=priors.from_unconstrained,
        observed={
            "y": (("obs",), data.y[obs]),
            "obs_theta_h": (("obs",), np.broadcast_to(scene.theta_h[:, None], obs.shape)[obs]),
            "obs_theta_d": (("obs",), np.broadcast_to(scene.theta_d[:, None], obs.shape)[obs]),
            "obs_channel": (("obs",), np.broadcast_to(np.arange(3), obs.shape)[obs]),
        },
        constant={
            "theta_h": (("theta_h",), reduced.theta_h),
            "theta_d": (("theta_d",), reduced.theta_d),
            "s2_noise": (("obs",), data.s2_noise[obs]),
            "cell_i_theta_h": (("obs",), np.broadcast_to(ih[:, None], obs.shape)[obs]),
            "cell_i_theta_d": (("obs",), np.broadcast_to(id_[:, None], obs.shape)[obs]),
            "dettest_prior": (("theta_h", "theta_d", "channel"), det.prior),
            "dettest_N": (("theta_h", "theta_d", "channel"), det.N),
            "dettest_valid": (("theta_h", "theta_d", "channel"), det.valid.astype(np.int8)),
        },
        log_likelihood_fn=lambda x: post.pointwise(x)[:, obs],
        derived=_derived(spec),
        attrs=attrs,
    )


def _raw_scene(table: BRDFTable, reduced: Reduced, options: FitOptions):
    """The ``scene="raw"`` data: a raw-bin subsample, σ0-only noise (see :class:`FitOptions`).

    Returns the scene, its :class:`FitData` (``s2_noise`` = 0) and each bin's cell indices.
    """
    if not 0.0 < options.raw_fraction <= 1.0:
        raise BadInput(f"raw_fraction must be in (0, 1], got {options.raw_fraction!r}")
    sample = subsample_raw(table, options.raw_fraction, seed=options.seed)
    scene = RawScene(sample)
    cut = np.radians(reduced.settings["theta_d_cut_deg"])
    mask = scene.channel_mask & (scene.theta_d < cut)[:, None]
    y = np.where(mask, np.log(np.where(mask, scene.values, 0.0) + reduced.eps), 0.0)
    data = FitData(y=y, s2_noise=np.zeros_like(y), mask=mask)
    return scene, data, (sample.index[:, 0], sample.index[:, 1])


def _noise_hint(priors: PriorSet, data: FitData) -> tuple[int, float] | None:
    """The surrogate's noise term: ``sigma0``'s column and the typical noise variance.

    Only where ``sigma0`` is sampled as ``log σ0`` (its default half-normal prior); other
    coordinates get the plain quadratic surrogate.
    """
    prior = priors["sigma0"]
    if prior.coordinate != "log" or prior.shift != 0.0:
        return None
    floor = float(np.median(data.s2_noise[data.mask])) if data.mask.any() else 0.0
    return len(priors) - 1, floor


def _channel_blocks(names: Sequence[str]) -> list[np.ndarray]:
    """Indices of each channel's parameters (``kd_R``, ``psd_b_R``…; not ``lambda_R_over_G``)."""
    blocks = [
        np.array([i for i, n in enumerate(names) if n.endswith(f"_{c}") and "_over_" not in n])
        for c in CHANNELS
    ]
    return [b for b in blocks if b.size]


#: Optima of the likelihood-only MAP search polished on the whole posterior, and the polish's
#: iteration caps (L-BFGS-B, then Newton): a climb of thousands of nats is Newton's work (on
#: nbrdf:brass, 150 L-BFGS-B iterations and 8 Newton steps once stopped 660 nats below the
#: optimum; 20 and up to 30 reach it, as on synthetic:metal-diffraction, in 1-3 s).
N_POLISHED, POLISH_MAXITER, POLISH_NEWTON_STEPS = 2, 20, 30


def _polish(post: LogPosterior, found, bounds: np.ndarray):
    """The best of the :data:`N_POLISHED` optima (by whole posterior) polished on ``post``.

    The dominance term can reorder the likelihood's optima: on nbrdf:brass at the batch's
    seed the likelihood's best optimum (α = 0.20, the lobe nearly off) is 285 nats above the
    one at α = 0.008, and 4400 nats below it once the derivative test's term is added.
    """
    values = post(found.optima)
    top = np.argsort(-np.where(np.isfinite(values), values, -np.inf))[:N_POLISHED]
    polished = [_polish_point(post, found.optima[i], bounds) for i in top]
    return max(polished, key=lambda r: r.log_post)


def _polish_point(post: LogPosterior, z: np.ndarray, bounds: np.ndarray):
    """The mode nearest ``z``: one L-BFGS-B start with the polish's larger caps, then Newton."""
    from bayesbrdf.inference.start import find_map

    return find_map(
        post,
        np.asarray(z)[None],
        bounds=bounds,
        n_starts=1,
        maxiter=POLISH_MAXITER,
        newton_steps=POLISH_NEWTON_STEPS,
        interval=post.priors.logit_columns(),
    )


def _guided_start(
    reference, spec: ModelSpec, names: tuple[str, ...], draws: np.ndarray
) -> dict[str, float] | None:
    """A MAP start (natural units) from the derivative test's specular fit, or None.

    The fit behind N_S (:class:`~bayesbrdf.dettest.specular.SpecularFit`) is Lambert + GGX +
    an f-only term fitted to the same data by linear least squares over a roughness grid, so
    its α lies in the data's own basin. It gives ``kd_c = π lambert_c``, ``alpha``, ``ks``
    (the channels' mean; per channel with free ks), Schlick's ``F0_c``, and for the 2015
    diffraction lobes ``psd_A``, ``psd_b = β λ`` and ``psd_c`` (medians over the channels with
    a term, or per channel), and ``sigma0`` (the median relative residual); every other
    parameter is the median of the prior ``draws``. None for a model without a GGX or
    Beckmann lobe, or when the test made no fit.

    Prior draws alone can all miss that basin: on nbrdf:brass at the batch's seed the 4 best
    of 2000 led the search to α = 0.15 with the lobe switched off (ks = 0.001), 4400 nats
    below the mode at α = 0.010, and the walkers took 1000-3000 steps to climb there.
    """
    if reference is None or spec.specular not in ("ggx", "beckmann"):
        return None
    start = dict(zip(names, np.median(draws, axis=0), strict=True))
    lam = dict(zip(CHANNELS, spec.wavelengths, strict=True))
    has_term = reference.f_amplitude > 0.0
    per_channel = {
        "kd": np.pi * reference.lambert,
        "ks": reference.ks,
        "F0": reference.F0,
        "psd_A": reference.f_amplitude,
        "psd_b": reference.f_beta * np.array([lam[c] for c in CHANNELS]),
        "psd_c": reference.f_exponent,
    }
    shared = {
        "alpha": reference.alpha,
        "ks": float(np.mean(reference.ks)),
        "sigma0": float(np.median(reference.rms)),
    }
    psd = spec.diffraction in ("diffraction", "diffraction-achromatic", "diffraction-free")
    if psd and has_term.any():
        for key in ("psd_A", "psd_b", "psd_c"):
            shared[key] = float(np.median(per_channel[key][has_term]))
        if spec.diffraction == "diffraction-achromatic":
            shared["psd_b"] = float(np.median(reference.f_beta[has_term])) * lam["G"]
    for name in names:
        key, _, channel = name.rpartition("_")
        if channel in CHANNELS and key in per_channel:
            if key.startswith("psd") and not (psd and has_term[CHANNELS.index(channel)]):
                continue
            start[name] = float(per_channel[key][CHANNELS.index(channel)])
        elif name in shared:
            start[name] = shared[name]
    return start


#: Starts of the MAP search stay within 1e-3 of a logit coordinate's interval from its ends.
START_LOGIT = math.log(999.0)


def _start_candidates(
    starts: Sequence[Mapping[str, float]], names: tuple[str, ...], priors: PriorSet
) -> np.ndarray:
    """Given start points (natural units), in sampler coordinates, kept off the support's ends.

    A start on a bound (the derivative test's Schlick fit gives F0 = 1 for a bright metal) is
    moved inside: by 1e-9 of its value for a log coordinate, and to ``|z| <=``
    :data:`START_LOGIT` for a logit coordinate, where the search can still move it (at
    ``|z| = 20`` the gradient through ``dx/dz`` is 2e-9 of the likelihood's and the search
    stays there).
    """
    rows = np.empty((len(starts), len(names)))
    for r, start in enumerate(starts):
        missing = [n for n in names if n not in start]
        if missing:
            raise ValueError(f"start point lacks parameter {missing[0]!r}")
        for i, n in enumerate(names):
            lo, hi = priors[n].support
            v = min(max(float(start[n]), lo), hi)
            if v == lo:
                v = lo + 1e-9 * max(abs(lo), 1.0)
            if v == hi:
                v = hi - 1e-9 * max(abs(hi), 1.0)
            rows[r, i] = v
    z = priors.to_unconstrained(rows)
    logit = priors.logit_columns()
    z[:, logit] = np.clip(z[:, logit], -START_LOGIT, START_LOGIT)
    return z


def replace_dominance(post: LogPosterior, dominance: DominanceTerm | None) -> LogPosterior:
    """The same log posterior with another dominance term (None: off)."""
    return LogPosterior(
        post.plan,
        post.priors,
        post.data,
        likelihood=post.likelihood,
        nu=post.nu,
        dominance=dominance,
        beta=post.beta,
        mixture_prior=post.mixture_prior,
    )


def _derived(spec: ModelSpec):
    """Derived quantities that are not sampled.

    Rayleigh-Rice's σ_rms (DESIGN §2.5); a tabulated NDF's half width and GGX-equivalent
    roughness (DESIGN §2.7).
    """
    names = (*spec.parameter_names, "sigma0")
    rayleigh = spec.diffraction == "rayleigh-rice"
    tabulated = spec.specular == "tabulated"
    if not (rayleigh or tabulated):
        return None

    def derived(x: np.ndarray) -> dict[str, np.ndarray]:
        out = {}
        if rayleigh:
            a, b, c = (x[:, names.index(n)] for n in ("psd_A", "psd_b", "psd_c"))
            out["sigma_rms"] = np.sqrt(2.0 * np.pi * a / (b * b * (c - 1.0)))
        if tabulated:
            from bayesbrdf.physics.tabulated import ggx_equivalent_alpha, spline_ndf

            cols = [names.index(n) for n in spec.ndf_coefficient_names]
            half = spline_ndf(spec.ndf_knots).half_width(x[:, cols])
            out["ndf_half_width"] = np.degrees(half)
            out["alpha_equivalent"] = ggx_equivalent_alpha(half)
        return out

    return derived


def _dominance_summary(post, det, scene, draws, rng, n_draws: int = 64) -> dict:
    """Posterior dominance map in brief: how the model answers the derivative test's question."""
    if post.plan.spec.diffraction is None or post.plan.spec.specular is None:
        return {"available": False}
    idx = rng.choice(len(draws), size=min(n_draws, len(draws)), replace=False)
    theta = np.ascontiguousarray(draws[idx, : post.n_physical])
    comp = post.plan.evaluate_components(theta)
    share = comp["diffraction"] / np.maximum(comp["diffraction"] + comp["specular"], 1e-300)
    mask = post.data.mask
    value_share = np.mean(share, axis=0)[mask]
    out = {
        "available": True,
        "value_share_mean": float(np.mean(value_share)),
        "cells_diffraction_larger": int(np.sum(value_share > 0.5)),
        "n_cells": int(mask.sum()),
    }
    if post.dominance is not None:
        q = post.dominance.model_prior(post.plan.evaluate(theta)).mean(axis=0)
        out["shape_prior_mean"] = float(q.mean())
        out["shape_cells_q_gt_0.9"] = int(np.sum(q > 0.9))
        out["data_cells_pi_gt_0.9"] = int(np.sum(post.dominance.prior > 0.9))
    if post.likelihood == "mixture":
        resp = post.responsibilities(np.ascontiguousarray(draws[idx])).mean(axis=0)[mask]
        out["mixture_responsibility_mean"] = float(resp.mean())
        out["mixture_cells_diffraction"] = int(np.sum(resp > 0.5))
    out["n_diffraction_cells_dettest"] = int(n_diffraction_cells(det))
    return out


def micro_geometry(params: dict, model: dict) -> dict:
    """The micro-geometry of DESIGN §2.5 with 94 % HDIs, in physical units.

    Parameters
    ----------
    params : dict
        Posterior summary per parameter (:func:`bayesbrdf.inference.results.summarize`).
    model : dict
        ``ModelSpec.to_dict()`` of the run.

    Returns
    -------
    dict
        ``available`` False unless the model has both a specular and a diffraction lobe;
        otherwise ``alpha`` (shape), ``correlation_length`` b in µm and ``psd_exponent`` c
        (spatial scale), ``rms_slope`` for Beckmann (α/√2 per axis) and ``sigma_rms`` in µm
        for Rayleigh-Rice, each with ``mean``, ``hdi_low``, ``hdi_high``, ``unit`` (``""``
        for dimensionless quantities). For a tabulated NDF ``alpha`` is the GGX roughness of
        the same half width (``alpha_equivalent``) and ``half_width`` is θ½ in degrees
        (:meth:`bayesbrdf.physics.tabulated.SplineNdf.half_width`).
    """
    effects = model["model"].split("+")
    ndf = next((e for e in effects if e in ("ggx", "beckmann", "tabulated")), None)
    b = next((n for n in ("psd_b", "psd_b_G") if n in params), None)
    if ndf is None or b is None or (ndf == "tabulated" and "alpha_equivalent" not in params):
        return {"available": False}

    def stat(name: str, unit: str, scale: float = 1.0) -> dict:
        p = params[name]
        return {k: scale * p[k] for k in ("mean", "hdi_low", "hdi_high")} | {"unit": unit}

    if ndf == "tabulated":
        out = {
            "available": True,
            "ndf": ndf,
            "alpha": stat("alpha_equivalent", "(GGX of the same half width)"),
            "half_width": stat("ndf_half_width", "deg"),
        }
    else:
        out = {"available": True, "ndf": ndf, "alpha": stat("alpha", "")}
    if ndf == "beckmann":
        out["rms_slope"] = stat("alpha", "(per axis)", 1.0 / np.sqrt(2.0))
    out["correlation_length"] = stat(b, "um")
    out["psd_exponent"] = stat(b.replace("psd_b", "psd_c"), "")
    if "sigma_rms" in params:
        out["sigma_rms"] = stat("sigma_rms", "um")
    return out


def run_summary(run) -> dict:
    """The DESIGN §8 summary of a run: parameters, convergence, LOO, micro-geometry.

    Parameters
    ----------
    run : xarray.DataTree
        A run from :func:`fit_table` or :func:`bayesbrdf.inference.results.read_run`.

    Returns
    -------
    dict
        ``parameters`` (:func:`bayesbrdf.inference.results.summarize`), ``converged``,
        ``n_steps``, ``burn``, ``thin``, ``n_walkers``, ``n_ensembles``, ``tau_max``,
        ``wall_s``, ``map_s``, ``loo`` (:func:`bayesbrdf.inference.results.loo_summary`),
        ``micro_geometry``, ``dominance``, ``truth``, ``seed``, and the run's ``max_steps``
        and ``backend`` (what a next step after a run that did not converge needs).
    """
    from bayesbrdf.inference.results import loo_summary, run_info, summarize

    info = run_info(run)
    sampling = info["sampling"]
    params = summarize(run)
    loo = loo_summary(run)
    return {
        "source": info.get("source"),
        "model": info["model"],
        "likelihood": info.get("likelihood"),
        "parameters": params,
        "converged": bool(sampling["converged"]),
        "n_steps": int(sampling["n_steps"]),
        "n_walkers": int(sampling["n_walkers"]),
        "n_ensembles": int(sampling["n_ensembles"]),
        "burn": int(sampling["burn"]),
        "thin": int(sampling["thin"]),
        "tau_max": float(max(sampling["tau"].values())),
        "wall_s": float(info["timings"]["wall_s"]),
        "map_s": float(info["timings"]["map_s"]),
        "loo": loo,
        "micro_geometry": micro_geometry(params, info["model"]),
        "dominance": info.get("dominance"),
        "truth": (info.get("truth") or {}).get("parameters"),
        "seed": info.get("seed"),
        "max_steps": (info.get("options") or {}).get("max_steps"),
        "backend": (info.get("options") or {}).get("backend"),
    }


def with_quick(options: FitOptions) -> FitOptions:
    """``options`` with the ``--quick`` settings."""
    return replace(options, **QUICK)


def resolve_out(path: str) -> Path:
    """Check an output path's directory exists (BadInput otherwise)."""
    p = Path(path)
    if not p.parent.exists():
        raise BadInput(f"output directory {p.parent} does not exist; create it first")
    if p.exists() and p.is_dir():
        raise BadInput(f"output path {p} is a directory; give a file name such as run.nc")
    return p
