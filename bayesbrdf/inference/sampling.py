"""An emcee driver: K independent ensembles, run in chunks until converged (DESIGN §6).

How a run goes:

1. ``starts`` (K, W, P) gives K ensembles of W walkers, in sampler coordinates; each ensemble
   should start from its own (overdispersed) point, its walkers in a small ball around it, so
   that nested R-hat can fail when the ensembles have not mixed.
2. Each ensemble is an ``emcee.EnsembleSampler`` with ``vectorize=True`` and the move mixture
   :data:`MOVES`: differential evolution (``DEMove``, weight 0.8: efficient on correlated,
   roughly Gaussian posteriors such as the BRDF models' amplitude-roughness trade-offs) and the
   affine-invariant stretch move (``StretchMove``, weight 0.2: robust, and it keeps walkers
   moving when DE's difference vectors are poorly scaled). With ``moves="surrogate"`` the
   ensembles make ``pilot`` such steps, then fit a surrogate of the log posterior to them
   (again every ``pilot`` steps until a fit settles, :mod:`bayesbrdf.inference.schedule`),
   and 80 % of the later steps are exact surrogate transitions
   (:mod:`bayesbrdf.inference.moves`); burn-in ends after the last change of a kernel. An
   ensemble stuck where another shows the posterior to have no mass is started again from
   ``redraw``, and a walker stuck far below the rest of its ensemble is moved onto one of
   their draws (:mod:`bayesbrdf.inference.restarts`).
3. All ensembles advance one chunk together (check points at every multiple of ``chunk``
   steps, and at ``max_steps``), each in its own thread, their calls of ``log_prob`` batched
   into one call for all K ensembles (:class:`~bayesbrdf.inference.lockstep.Lockstep`; each
   chain is bitwise what its ensemble gives alone); then, on all K·W walkers pooled:

   - τ = integrated autocorrelation time per parameter, measured on the second half of the
     chain (less affected by the start), or after the last change of a kernel when that is
     later; τ_max = max τ.
   - burn-in = ceil(5 τ_max) steps, and at least up to the last change of a kernel;
     thin = max(1, floor(τ_min / 2)). When the chain is not longer than the burn-in plus 4
     thinned draws, burn-in falls back to half the chain and the run cannot be converged.
   - converged when nested R-hat (ensembles as superchains, walkers as chains) <=
     ``max_nested_rhat`` and bulk ESS (all walkers pooled, post burn-in) >= ``min_ess`` for
     every parameter (:func:`bayesbrdf.inference.diagnostics.convergence`).

   The run stops when converged, or at ``max_steps`` with ``converged = False``.

Reproducibility: per-ensemble seeds come from ``numpy.random.SeedSequence(seed).spawn(K)``;
each sampler's ``RandomState`` (MT19937) is set from its child seed explicitly, and emcee never
touches numpy's global generator. Same seed, starts, chunk and ``max_steps`` -> bitwise identical
draws. A chain does not depend on where the chunk boundaries fall, only the stopping point does.

Resumable runs: ``backend`` names one HDF5 file holding one ``emcee.backends.HDFBackend`` group
per ensemble (``ensemble_0``, ``ensemble_1``, ...), with root attributes recording the seed and
shape (``bayesbrdf_sampling``, ``seed``, ``n_ensembles``, ``n_walkers``, ``n_dim``, ``chunk``).
Each step is stored with the sampler's RNG state, so ``resume=True`` continues exactly where
the file ends: a run stopped at ``max_steps`` and resumed to a larger ``max_steps`` gives draws
bitwise identical to an uninterrupted run with the same seed and chunking. Steps are buffered
in memory and written once per chunk (the stock backend reopens the file at every step, which
measured 15 ms per step and ensemble for 32 walkers in 12 dimensions), in the stock layout:
``emcee.backends.HDFBackend(path, name="ensemble_0", read_only=True)`` reads the file. A run
killed mid-chunk resumes from the last complete chunk; one killed inside a flush, from the
acceptance counts and RNG state of the checkpoint slot whose step matches ``iteration``
(DESIGN §10). Without ``resume`` an existing backend
file is replaced. A new backend also stores the run's *start record* (group ``start``: the MAP
and the walkers' starting points), so that a resumed fit skips its MAP search
(:func:`read_start_record`).

Bad input (wrong shapes, starts outside the support, a foreign backend file) raises
:class:`~bayesbrdf.core.errors.BadInput`; a ``log_prob`` that returns NaN or +inf during the run
raises :class:`~bayesbrdf.core.errors.WorkFailed` (emcee would otherwise silently reject NaN).
"""

import contextlib
import functools
import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bayesbrdf.core.atomic import atomic_path
from bayesbrdf.core.errors import BadInput, WorkFailed
from bayesbrdf.inference.diagnostics import convergence, integrated_time
from bayesbrdf.inference.lockstep import Lockstep
from bayesbrdf.inference.moves import (
    DEFAULT_PILOT,
    MOVE_SETS,
    MOVES,
    TRANSITION_WEIGHT,
    emcee_moves,
)
from bayesbrdf.inference.restarts import MAX_RESTARTS, bulk_draws, stationary, strays, stuck
from bayesbrdf.inference.schedule import (
    DROPPED,
    FAILED,
    FITTED,
    MIN_TRIAL_ACCEPTANCE,
    POOR,
    RESTARTED,
    SETTLED,
    SETTLED_SHARE,
    TRIAL_TRANSITIONS,
    SurrogateSchedule,
)
from bayesbrdf.inference.surrogate import QuadraticSurrogate, fit_surrogate

__all__ = [
    "BACKEND_MARKER",
    "DEFAULT_CHUNK",
    "DEFAULT_PILOT",
    "MOVES",
    "SamplingResult",
    "check_resumable",
    "read_start_record",
    "resume_settings",
    "sample_ensembles",
]

#: Steps between convergence checks.
DEFAULT_CHUNK = 200
#: Root attribute that marks a bayesbrdf backend file.
BACKEND_MARKER = "bayesbrdf_sampling"
_BACKEND_FORMAT = 1
#: Prefix of the attributes that say what posterior a backend's chains are of.
_FINGERPRINT = "fingerprint_"
#: Group of a backend holding the start record (the MAP and the walkers' starts).
_START = "start"
#: Prefix of an ensemble group's two checkpoint slots: the acceptance counts and RNG state at
#: a step, written before ``iteration`` so that a kill inside a flush leaves the state of the
#: step ``iteration`` names in the other slot (:func:`_restore_checkpoint`).
_SLOT = "bayesbrdf_slot"


@dataclass
class SamplingResult:
    """What :func:`sample_ensembles` returns.

    Attributes
    ----------
    chains : numpy.ndarray, shape (K·W, n_kept, P)
        Post burn-in, thinned draws in sampler coordinates; walker i belongs to ensemble
        ``i // W``.
    lp : numpy.ndarray, shape (K·W, n_kept)
        Log posterior (as returned by ``log_prob``) at those draws.
    ensemble : numpy.ndarray of int, shape (K·W,)
        Ensemble of each walker.
    n_steps : int
        Steps per walker, burn-in included.
    burn, thin : int
        Burn-in steps discarded and thinning applied.
    tau : numpy.ndarray, shape (P,)
        Integrated autocorrelation time per parameter, in steps.
    converged : bool
        The verdict of the last check (module docstring).
    diagnostics : dict
        :func:`~bayesbrdf.inference.diagnostics.convergence` of the kept draws.
    wall_s : float
        Wall time of this call (a resumed run counts only its own part).
    acceptance : numpy.ndarray, shape (K·W,)
        Acceptance fraction of each walker over all steps.
    names : tuple of str
        Parameter names (``p0``, ``p1``, ... when none were given).
    seed : int
        The seed.
    surrogates : tuple of QuadraticSurrogate or None
        ``moves="surrogate"``: the surrogate each ensemble samples with at the end (None:
        plain steps); empty otherwise. A warm start for a refit (``sample_ensembles(
        surrogates=)``).
    """

    chains: np.ndarray
    lp: np.ndarray
    ensemble: np.ndarray
    n_steps: int
    burn: int
    thin: int
    tau: np.ndarray
    converged: bool
    diagnostics: dict
    wall_s: float
    acceptance: np.ndarray
    names: tuple[str, ...] = ()
    seed: int = 0
    settings: dict = field(default_factory=dict)
    surrogates: tuple = ()

    def to_dict(self) -> dict:
        """Everything but the draws, JSON-ready, for provenance and summaries."""
        return {
            "n_steps": self.n_steps,
            "burn": self.burn,
            "thin": self.thin,
            "n_kept": int(self.chains.shape[1]),
            "n_ensembles": int(len(np.unique(self.ensemble))),
            "n_walkers": int(self.chains.shape[0]),
            "tau": dict(zip(self.names, (float(t) for t in self.tau), strict=True)),
            "converged": bool(self.converged),
            "wall_s": float(self.wall_s),
            "acceptance_mean": float(np.mean(self.acceptance)),
            "seed": int(self.seed),
            **self.settings,
            "diagnostics": self.diagnostics,
        }


def _checked(log_prob: Callable[[np.ndarray], np.ndarray]) -> Callable[[np.ndarray], np.ndarray]:
    """Wrap ``log_prob`` so that a wrong shape, NaN or +inf stops the run with a clear error."""

    def checked(z: np.ndarray) -> np.ndarray:
        lp = np.asarray(log_prob(z), dtype=float)
        if lp.shape != (z.shape[0],):
            raise WorkFailed(
                f"log_prob returned shape {lp.shape} for {z.shape[0]} walkers; it must return "
                f"one value per row of its (W, P) input"
            )
        bad = np.isnan(lp) | (lp == np.inf)
        if bad.any():
            i = int(np.argmax(bad))
            raise WorkFailed(
                f"log_prob returned {lp[i]} at {int(bad.sum())} of {lp.size} points (first at "
                f"z = {np.array2string(z[i], precision=5)}); it must be finite or -inf"
            )
        return lp

    return checked


def _check_starts(starts: np.ndarray, log_prob: Callable, names: Sequence[str]) -> None:
    """Starting walkers must be finite, inside the support and linearly independent."""
    from emcee.ensemble import walkers_independent

    k_ens, n_walk, n_dim = starts.shape
    for k in range(k_ens):
        lp = log_prob(starts[k])
        if not np.all(np.isfinite(lp)):
            w = int(np.argmax(~np.isfinite(lp)))
            raise BadInput(
                f"start of ensemble {k}, walker {w} has log posterior {lp[w]}: it lies outside "
                f"the support; start every walker where the posterior is positive"
            )
        if not walkers_independent(starts[k]):
            raise BadInput(
                f"the {n_walk} starting walkers of ensemble {k} are not linearly independent "
                f"in {n_dim} dimensions ({', '.join(names)}); spread them in a small ball"
            )


def _buffered_backend_class():
    """An ``HDFBackend`` that writes the steps of a chunk at once (module docstring)."""
    import emcee

    class BufferedHDFBackend(emcee.backends.HDFBackend):
        """Keeps steps in memory until :meth:`flush`; the file layout is emcee's own.

        The ensembles' threads (:class:`~bayesbrdf.inference.lockstep.Lockstep`) share one
        file, and HDF5 refuses to open a file for writing that is open for reading, so the
        file is opened by one backend at a time.
        """

        _file_lock = threading.RLock()

        def __init__(self, *args, **kwargs) -> None:
            super().__init__(*args, **kwargs)
            self._steps: list = []

        @contextlib.contextmanager
        def open(self, mode="r"):
            with self._file_lock, super().open(mode) as f:
                yield f

        def save_step(self, state, accepted) -> None:
            if state.blobs is not None:
                raise WorkFailed("log_prob must not return blobs")
            self._steps.append(
                (state.coords.copy(), state.log_prob.copy(), accepted.copy(), state.random_state)
            )

        def flush(self) -> None:
            """Write the buffered steps, their acceptance counts and the last RNG state.

            The counts and the state go first to the checkpoint slot that does not hold the
            current ``iteration``'s, then to emcee's own places, then ``iteration``: a kill
            anywhere in between leaves the previous step's counts and state in the other slot.
            """
            if not self._steps:
                return
            coords, log_prob, accepted, states = zip(*self._steps, strict=True)
            with self.open("a") as f:
                g = f[self.name]
                start, n = int(g.attrs["iteration"]), len(coords)
                total = np.asarray(g["accepted"][:]) + np.sum(accepted, axis=0)
                slot = 1 if g.attrs.get(f"{_SLOT}0_step") == start else 0
                g.attrs[f"{_SLOT}{slot}_accepted"] = total
                for i, value in enumerate(states[-1]):
                    g.attrs[f"{_SLOT}{slot}_random_state_{i}"] = value
                g.attrs[f"{_SLOT}{slot}_step"] = start + n
                if g["chain"].shape[0] < start + n:
                    g["chain"].resize(start + n, axis=0)
                    g["log_prob"].resize(start + n, axis=0)
                g["chain"][start : start + n] = np.stack(coords)
                g["log_prob"][start : start + n] = np.stack(log_prob)
                g["accepted"][:] = total
                for i, value in enumerate(states[-1]):
                    g.attrs[f"random_state_{i}"] = value
                g.attrs["iteration"] = start + n
            self._steps.clear()

    return BufferedHDFBackend


def _open_backends(
    path: str | Path,
    *,
    resume: bool,
    seed: int,
    shape: tuple[int, int, int],
    chunk: int,
    moves: str,
    pilot: int,
    fingerprint: Mapping[str, str] | None = None,
    start_record: Mapping[str, np.ndarray] | None = None,
) -> list:
    """One emcee HDFBackend per ensemble, in one file (module docstring)."""
    import h5py

    path = Path(path)
    fingerprint = dict(fingerprint or {})
    expected = _settings(seed=seed, shape=shape, moves=moves, pilot=pilot)
    if resume:
        check_resumable(path, fingerprint, settings=expected)
        _restore_checkpoint(path, shape[0])
    else:
        if not path.parent.is_dir():
            raise BadInput(f"backend directory {path.parent} does not exist; create it first")
        with atomic_path(path) as tmp:
            with h5py.File(tmp, "w") as f:
                f.attrs[BACKEND_MARKER] = _BACKEND_FORMAT
                f.attrs["chunk"] = chunk
                f.attrs["moves"] = moves
                for key, value in expected.items():
                    f.attrs[key] = value
                for name, text in fingerprint.items():
                    f.attrs[f"{_FINGERPRINT}{name}"] = text
                for name, array in (start_record or {}).items():
                    f.create_dataset(f"{_START}/{name}", data=np.asarray(array))
    backend_class = _buffered_backend_class()
    return [backend_class(str(path), name=f"ensemble_{k}") for k in range(shape[0])]


def _check_fingerprint(path: Path, attrs: Mapping, fingerprint: Mapping[str, str]) -> None:
    for key, value in fingerprint.items():
        written = attrs.get(f"{_FINGERPRINT}{key}")
        written = written.decode() if isinstance(written, bytes) else written
        if written != value:
            raise BadInput(
                f"cannot resume from {path}: its chains are of {key} {written!r}, this run's "
                f"{key} is {value!r}; resume only the chains of the same fit, or start new "
                "chains without resume"
            )


def _settings(
    *, seed: int, shape: tuple[int, int, int], moves: str, pilot: int
) -> dict[str, int | str]:
    """The sampler settings a backend records and a resumed run must repeat."""
    k_ens, n_walk, n_dim = shape
    settings: dict[str, int | str] = {
        "seed": int(seed), "n_ensembles": k_ens, "n_walkers": n_walk, "n_dim": n_dim,
        "moves": moves,
    }  # fmt: skip
    if moves == "surrogate":
        settings["pilot"] = int(pilot)
    return settings


def _restore_checkpoint(path: Path, n_ensembles: int) -> None:
    """Put back the acceptance counts and RNG state of the step each group's ``iteration`` names.

    A kill inside a flush can leave emcee's ``accepted`` and ``random_state_*`` one chunk ahead
    of ``iteration``; the checkpoint slot whose step equals ``iteration`` holds the right ones.
    A group at step 0 starts afresh (counts zeroed; the sampler seeds its RNG); one written
    before slots existed is left as it is.
    """
    import h5py

    with h5py.File(path, "a") as f:
        for k in range(n_ensembles):
            name = f"ensemble_{k}"
            if name not in f:
                continue
            g = f[name]
            it = int(g.attrs.get("iteration", 0))
            slots = [s for s in (0, 1) if f"{_SLOT}{s}_step" in g.attrs]
            if it == 0:  # a first flush that did not finish: start afresh
                g["accepted"][:] = 0
                continue
            if not slots:
                continue
            match = [s for s in slots if int(g.attrs[f"{_SLOT}{s}_step"]) == it]
            if not match:
                raise BadInput(
                    f"cannot resume from {path}: {name} is at step {it} but holds no RNG state "
                    "for it; run without resume"
                )
            pre = f"{_SLOT}{match[0]}_"
            g["accepted"][:] = g.attrs[f"{pre}accepted"]
            for key in [a for a in g.attrs if a.startswith(f"{pre}random_state_")]:
                g.attrs[key.removeprefix(pre)] = g.attrs[key]


def check_resumable(
    path: str | Path,
    fingerprint: Mapping[str, str],
    *,
    settings: Mapping[str, int | str] | None = None,
) -> None:
    """Refuse, before any work, to resume chains written for another posterior or sampler.

    Parameters
    ----------
    path : str or pathlib.Path
        The backend file.
    fingerprint : mapping of str to str
        What the chains must be of (e.g. the source's SHA-256, the model, the priors), as
        :func:`sample_ensembles` stores it when it creates the backend.
    settings : mapping, optional
        The sampler settings to repeat: ``seed``, ``n_ensembles``, ``n_walkers``, ``n_dim``,
        ``moves`` (and ``pilot`` with surrogate moves), as :func:`resume_settings` gives them.

    Raises
    ------
    BadInput
        When the file is missing, is not a bayesbrdf backend, or any entry differs (a backend
        written before fingerprints were stored has none, and is refused too).
    """
    path = Path(path)
    attrs = _backend_attrs(path)
    for key, value in (settings or {}).items():
        written = attrs.get(key, "de-stretch" if key == "moves" else None)
        written = written.decode() if isinstance(written, bytes) else written
        same = str(written) == value if isinstance(value, str) else _as_int(written) == value
        if not same:
            raise BadInput(
                f"cannot resume from {path}: it was written with {key} = {written}, this run "
                f"has {key} = {value}; use the same settings"
            )
    _check_fingerprint(path, attrs, fingerprint)


def resume_settings(
    *, seed: int, shape: tuple[int, int, int], moves: str, pilot: int = DEFAULT_PILOT
) -> dict[str, int | str]:
    """The settings :func:`check_resumable` compares, for ``shape`` = (K, W, P) walkers."""
    return _settings(seed=seed, shape=shape, moves=moves, pilot=pilot)


def _as_int(value) -> int | None:
    try:
        return int(value)
    except (TypeError, ValueError):
        return None


def read_start_record(path: str | Path) -> dict[str, np.ndarray] | None:
    """The start record a backend was created with (its ``start`` group), or None.

    None for a backend written before start records were stored (the fit then searches its
    MAP again). The file must be a readable bayesbrdf backend (:func:`check_resumable`).
    """
    import h5py

    path = Path(path)
    _backend_attrs(path)
    with h5py.File(path, "r") as f:
        if _START not in f:
            return None
        return {name: np.asarray(ds[()]) for name, ds in f[_START].items()}


def _backend_attrs(path: Path) -> dict:
    """The root attributes of a backend to resume; BadInput if it is not one."""
    import h5py

    if not path.is_file():
        raise BadInput(f"cannot resume: backend file {path} does not exist; run without resume")
    try:
        with h5py.File(path, "r") as f:
            attrs = dict(f.attrs)
    except OSError as e:
        raise BadInput(f"cannot resume from {path}: not a readable HDF5 file ({e})") from None
    if BACKEND_MARKER not in attrs:
        raise BadInput(
            f"cannot resume from {path}: it is not a bayesbrdf sampling backend "
            f"(no {BACKEND_MARKER!r} attribute)"
        )
    return attrs


def _fit_surrogate(
    sampler, step: int, pilot: int, noise, bounds, previous: QuadraticSurrogate | None
) -> tuple[str, QuadraticSurrogate | None]:
    """Fit one ensemble's surrogate to its last ``3 pilot / 4`` steps before ``step``.

    Returns the outcome for :class:`~bayesbrdf.inference.schedule.SurrogateSchedule` and the
    fit (None when it failed). It is ``SETTLED`` when ``previous`` (the fit a pilot earlier,
    or None) holds :data:`~bayesbrdf.inference.schedule.SETTLED_SHARE` of the draws in its box
    and the walkers are not climbing (:func:`_climbing`).
    """
    column, floor = noise if noise is not None else (None, 0.0)
    x = sampler.get_chain()[step - 3 * pilot // 4 : step].reshape(-1, sampler.ndim)
    window = sampler.get_log_prob()[step - 3 * pilot // 4 : step]  # (steps, walkers)
    fitted = fit_surrogate(x, window.reshape(-1), noise_column=column, floor=floor, bounds=bounds)
    if fitted is None:
        return FAILED, None
    settled = (
        previous is not None
        and previous.share_inside(x) >= SETTLED_SHARE
        and not _climbing(window, sampler.ndim)
    )
    return (SETTLED if settled else FITTED), fitted


def _climbing(lp: np.ndarray, n_dim: int) -> bool:
    """Whether the walkers' log posterior (steps, walkers) still rises across the window.

    The mean of the last quarter of the steps against the first: a rise of more than
    ``sqrt(P / 2)`` nats, the sd of the log posterior over a P-dimensional Gaussian bulk, is
    a climb. In the bulk the two means differ by far less (each averages a quarter of the
    steps of every walker: with 32 walkers and τ ≥ the quarter, the difference has an sd of
    about a quarter of that). On nbrdf:brass started 4400 nats below its bulk, an ensemble
    whose walkers rose 6 nats over the last 75 steps had its fit settle at step 300 with a
    spread rule (90 % of the draws in the previous box), and its surrogate then held the
    walkers back for 2000 steps.
    """
    lp = lp[:, np.all(np.isfinite(lp), axis=0)]
    if lp.shape[1] == 0:
        return False
    q = max(1, lp.shape[0] // 4)
    return bool(lp[-q:].mean() - lp[:q].mean() > np.sqrt(n_dim / 2.0))


def _trial(move, sampler, step: int, surrogate, log_prob, seed: int, k: int, state=None) -> float:
    """The trial acceptance of ``surrogate`` from ensemble ``k``'s walkers at ``step``.

    See :mod:`bayesbrdf.inference.schedule`; the generator is seeded by ``(seed, k, step)``,
    so a resumed run's replay of the fit repeats the trial. ``state``: the walkers'
    (coordinates, log posterior) when the sampler has no chain yet (step 0).
    """
    if state is None:  # the walkers at ``step`` only
        state = (sampler.get_chain(discard=step - 1)[0], sampler.get_log_prob(discard=step - 1)[0])
    random = np.random.RandomState(np.random.MT19937(np.random.SeedSequence([seed, k, step])))
    kept, move.surrogate = move.surrogate, surrogate
    try:
        return move.trial_acceptance(*state, log_prob, random, TRIAL_TRANSITIONS)
    finally:
        move.surrogate = kept


def _store_surrogate(backend, step: int, surrogate: QuadraticSurrogate | None) -> None:
    """Record in the ensemble's backend group the surrogate it samples with from ``step``."""
    if backend is None:
        return
    with backend.open("a") as f:
        g = f[backend.name]
        g.attrs["surrogate_step"] = step
        g.attrs["surrogate_fitted"] = int(surrogate is not None)
        if surrogate is not None:
            for key, value in surrogate.to_arrays().items():
                g.attrs[f"surrogate_{key}"] = value


def _surrogate_info(move, chains: np.ndarray, lp: np.ndarray) -> dict:
    """A transition move's surrogate and acceptance, and its error on the kept draws.

    ``error_sd`` is the standard deviation of surrogate minus log posterior over the kept
    draws (``chains``, ``lp`` of this ensemble): what the acceptance of transitions depends on.
    """
    sur = move.surrogate
    info: dict = {"fitted": sur is not None}
    if sur is not None:
        form = "noise" if sur.noise_column >= 0 else "quadratic"
        info.update(form=form, rms_fit=float(sur.rms), n_points=int(sur.n_points))
        error = sur(chains.reshape(-1, chains.shape[-1])) - lp.reshape(-1)
        error = error[np.isfinite(error)]
        info["error_sd"] = float(np.std(error)) if error.size else None
    if move.n_proposed:
        info["transition_acceptance"] = move.n_accepted / move.n_proposed
    return info


@dataclass
class _Check:
    """The outcome of one convergence check."""

    n_steps: int
    burn: int
    thin: int
    tau: np.ndarray
    chains: np.ndarray
    lp: np.ndarray
    diagnostics: dict
    converged: bool


def _check(
    samplers: list, names: tuple[str, ...], ensemble: np.ndarray, min_burn: int, **thresholds
) -> _Check:
    """Burn-in (at least ``min_burn``), thinning and convergence on all walkers pooled."""
    n = min(s.iteration for s in samplers)
    x = np.concatenate([s.get_chain()[:n] for s in samplers], axis=1)  # (n, K·W, P)
    lp = np.concatenate([s.get_log_prob()[:n] for s in samplers], axis=1)  # (n, K·W)
    # τ of the kernel in use: on the second half, or after the last change of a kernel (or a
    # restart) if that is later; on nbrdf:chrome the chain before its last restart at step
    # 1600 held jumps of hundreds of nats between modes, and τ from steps 900-1800 was 116.
    tau = integrated_time(x[max(n // 2, min_burn) :] if n - min_burn >= 2 else x[n // 2 :])
    tau_max, tau_min = float(np.max(tau)), float(np.min(tau))
    burn = max(math.ceil(5 * tau_max), min_burn) if math.isfinite(tau_max) else n
    thin = max(1, int(tau_min // 2)) if math.isfinite(tau_min) else 1
    enough = burn + 4 * thin <= n
    if not enough:  # too short to discard 5 tau: keep the second half, never converged
        burn = n // 2
    kept = np.swapaxes(x[burn::thin], 0, 1)  # (K·W, n_kept >= 1, P)
    kept_lp = lp[burn::thin].T
    diag = convergence(kept, ensemble, names, tau=tau, steps_per_draw=thin, **thresholds)
    return _Check(n, burn, thin, tau, kept, kept_lp, diag, enough and diag["converged"])


def sample_ensembles(
    log_prob: Callable[[np.ndarray], np.ndarray],
    starts: np.ndarray,
    *,
    seed: int,
    max_steps: int,
    chunk: int = DEFAULT_CHUNK,
    min_ess: float = 400.0,
    max_nested_rhat: float = 1.01,
    backend: str | Path | None = None,
    resume: bool = False,
    progress: bool = False,
    report: Callable[[str], None] | None = None,
    names: Sequence[str] | None = None,
    moves: str = "de-stretch",
    pilot: int = DEFAULT_PILOT,
    noise: tuple[int, float] | None = None,
    bounds: np.ndarray | None = None,
    fingerprint: Mapping[str, str] | None = None,
    start_record: Mapping[str, np.ndarray] | None = None,
    redraw: Callable[[np.ndarray, int, np.random.Generator], np.ndarray] | None = None,
    surrogates: Sequence[QuadraticSurrogate | None] | None = None,
) -> SamplingResult:
    """Run K emcee ensembles in chunks until converged or ``max_steps``.

    Parameters
    ----------
    log_prob : callable
        Vectorised log posterior in sampler coordinates: (W, P) array -> (W,) array. It must
        return ``-inf`` outside the support, never NaN.
    starts : numpy.ndarray, shape (K, W, P)
        Starting walkers of K independent ensembles (K >= 2 for nested R-hat; 4 is a good
        default), each with W >= 2P walkers.
    seed : int
        Seed of every random choice (module docstring).
    max_steps : int
        Step cap per walker, burn-in included.
    chunk : int, default :data:`DEFAULT_CHUNK`
        Steps between convergence checks.
    min_ess, max_nested_rhat : float
        Convergence thresholds (bulk ESS pooled over walkers; nested R-hat).
    backend : str or pathlib.Path, optional
        HDF5 file for a resumable run (module docstring).
    resume : bool, default False
        Continue the run stored in ``backend`` (its seed and shapes must match).
    progress : bool, default False
        Show a tqdm progress bar on stderr.
    report : callable, optional
        Without the bar: told each convergence check in one line (``"sampling: step 400 of
        6000, tau 24, nested R-hat 1.052, min ESS 120"``), for logs that are no terminal.
    names : sequence of str, optional
        Parameter names for the diagnostics (default ``p0``, ``p1``, ...).
    moves : {"de-stretch", "surrogate"}, default "de-stretch"
        The move set (:mod:`bayesbrdf.inference.moves`); a fit's default, ``auto``, is resolved
        before it gets here (:func:`bayesbrdf.fitting.resolve_moves`).
    pilot : int, default :data:`DEFAULT_PILOT`
        ``moves="surrogate"``: plain steps before each ensemble's surrogate is fitted to the
        last three quarters of them. It is fitted again every ``pilot`` steps until a fit
        settles (:mod:`bayesbrdf.inference.schedule`); everything before the last change of
        a kernel is burn-in.
    noise : (int, float), optional
        ``moves="surrogate"``: the column of ``log σ0`` and the variance floor of the
        surrogate's noise term (:mod:`bayesbrdf.inference.surrogate`); None for a plain
        quadratic.
    bounds : numpy.ndarray, optional
        ``moves="surrogate"``: (P, 2) the support of ``log_prob`` in its coordinates (may be
        infinite); each surrogate's box is cut to it (:func:`~bayesbrdf.inference.surrogate.
        fit_surrogate`).
    fingerprint : mapping of str to str, optional
        With ``backend``: what the chains are of (the source, the model, the priors, ...),
        stored in a new backend and required equal to resume one (:func:`check_resumable`).
    start_record : mapping of str to numpy.ndarray, optional
        With a new ``backend``: arrays stored in its ``start`` group (e.g. the MAP), read back
        by :func:`read_start_record` when the run is resumed.
    redraw : callable, optional
        ``moves="surrogate"``: ``redraw(z, n, rng)`` gives (n, W, P) new walkers for n
        ensembles, from the distribution ``starts`` were drawn from re-centred on the mode
        nearest ``z`` (the best draw of the run's best ensemble); stuck ensembles are started
        again with them (:mod:`bayesbrdf.inference.restarts`; ``rng`` is seeded by the seed
        and the step). None: no restarts.
    surrogates : sequence of QuadraticSurrogate or None, optional
        ``moves="surrogate"``, without a backend: a warm kernel per ensemble (e.g. the
        surrogates of a fit to nearly the same data, :attr:`SamplingResult.surrogates`). Each
        is tried on the starting walkers; one that passes is used from step 0 as a settled fit
        (tried again at every pilot, dropped when it fails), so the ensemble skips the pilot.

    Returns
    -------
    SamplingResult

    Raises
    ------
    BadInput
        For wrong shapes or settings, starts outside the support, or an unusable backend.
    WorkFailed
        When ``log_prob`` returns NaN, +inf or a wrong shape during the run.
    """
    import emcee

    t0 = time.perf_counter()
    starts = np.asarray(starts, dtype=float)
    if starts.ndim != 3:
        raise BadInput(f"starts must be (ensembles, walkers, parameters), got shape {starts.shape}")
    k_ens, n_walk, n_dim = starts.shape
    names = tuple(names) if names is not None else tuple(f"p{i}" for i in range(n_dim))
    if len(names) != n_dim:
        raise BadInput(f"{len(names)} names for {n_dim} parameters")
    if k_ens < 2:
        raise BadInput(f"need at least 2 ensembles for nested R-hat, got {k_ens}")
    if n_walk < 2 * n_dim:
        raise BadInput(f"need at least 2P = {2 * n_dim} walkers per ensemble, got {n_walk}")
    if not np.all(np.isfinite(starts)):
        raise BadInput("starts contain NaN or infinite values")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise BadInput(f"seed must be a non-negative integer, got {seed!r}")
    if max_steps < 1 or chunk < 1:
        raise BadInput(f"max_steps and chunk must be >= 1, got {max_steps} and {chunk}")
    if resume and backend is None:
        raise BadInput("resume needs a backend file")
    if moves not in MOVE_SETS:
        raise BadInput(f"unknown move set {moves!r}; valid: {', '.join(MOVE_SETS)}")
    surrogate = moves == "surrogate"
    if surrogate and not 4 <= pilot < max_steps:
        raise BadInput(f"pilot must be >= 4 and below max_steps = {max_steps}, got {pilot}")
    if surrogates is not None and not (surrogate and backend is None):
        raise BadInput("warm surrogates need moves='surrogate' and no backend")
    if surrogates is not None and len(surrogates) != k_ens:
        raise BadInput(f"{len(surrogates)} warm surrogates for {k_ens} ensembles")

    checked = _checked(log_prob)
    together = Lockstep(checked)
    backends: list = [None] * k_ens
    if backend is not None:
        backends = _open_backends(
            backend, resume=resume, seed=int(seed), shape=starts.shape, chunk=chunk, moves=moves,
            pilot=pilot, fingerprint=fingerprint, start_record=start_record,
        )  # fmt: skip
    samplers, transitions = [], []
    children = np.random.SeedSequence(int(seed)).spawn(k_ens)
    for k in range(k_ens):
        log_prob_k = together.client(k)
        move_list = emcee_moves(moves)
        if surrogate:
            transitions.append(move_list[0][0])
        try:
            sampler = emcee.EnsembleSampler(
                n_walk, n_dim, log_prob_k, moves=move_list, vectorize=True, backend=backends[k]
            )
        except (OSError, ValueError) as e:
            raise BadInput(f"cannot use backend {backend} for ensemble {k}: {e}") from None
        # emcee's wrapper of log_prob prints the walkers and a traceback to stdout on any
        # exception (an ensemble stopped by its partner's error included); errors here are
        # raised with their own message, so the function is called directly.
        sampler.log_prob_fn = log_prob_k
        if sampler.iteration == 0:  # a fresh start (a resumed group carries its own state)
            state = np.random.RandomState(np.random.MT19937(children[k])).get_state()
            sampler.random_state = state
            if sampler.random_state[2] != state[2] or not np.array_equal(
                sampler.random_state[1], state[1]
            ):
                raise WorkFailed("could not seed emcee's random state")
        samplers.append(sampler)
    if any(s.iteration == 0 for s in samplers):
        _check_starts(starts, checked, names)

    ensemble = np.repeat(np.arange(k_ens), n_walk)
    thresholds = {"min_ess": min_ess, "max_nested_rhat": max_nested_rhat}
    done = min(s.iteration for s in samplers)
    schedule = SurrogateSchedule(pilot, k_ens) if surrogate else None

    last_fit: list[QuadraticSurrogate | None] = [None] * k_ens

    trials: list[list[list]] = [[] for _ in range(k_ens)]

    def passes_trial(k: int, step: int, surrogate: QuadraticSurrogate | None, state=None) -> bool:
        acceptance = _trial(transitions[k], samplers[k], step, surrogate, checked, seed, k, state)
        trials[k].append([int(step), acceptance])
        return acceptance >= MIN_TRIAL_ACCEPTANCE

    def fit(k: int, step: int) -> str:
        """Ensemble k's fit at ``step``; its move samples with it if the schedule uses it.

        An ensemble that samples with a settled fit tries it again instead, and drops it
        (back to plain steps and fitting) when the trial fails.
        """
        assert schedule is not None
        if schedule.monitoring(k):
            if passes_trial(k, step, last_fit[k]):
                return SETTLED
            schedule.record(k, step, DROPPED)
            transitions[k].surrogate = None
            _store_surrogate(backends[k], step, None)
            return DROPPED
        previous = last_fit[k] if schedule.may_settle(k) else None
        outcome, last_fit[k] = _fit_surrogate(samplers[k], step, pilot, noise, bounds, previous)
        if schedule.would_use(k, outcome) and not passes_trial(k, step, last_fit[k]):
            outcome = POOR
        schedule.record(k, step, outcome)
        used = last_fit[k] if schedule.uses(k) else None
        if used is not transitions[k].surrogate:
            transitions[k].surrogate = used
            _store_surrogate(backends[k], step, used)
        return outcome

    restarted: dict[int, np.ndarray] = {}  # new walkers of ensembles restarted at ``done``

    def restart_stuck(step: int) -> None:
        """Restart the stuck ensembles, and move the other ensembles' stray walkers."""
        assert schedule is not None
        if redraw is None:
            return
        q = 3 * pilot // 4
        window = [
            (s.get_chain(discard=step - q)[:q], s.get_log_prob(discard=step - q)[:q])
            for s in samplers
        ]
        calm = [not _climbing(lp, n_dim) for _, lp in window]

        def settled(k: int) -> bool:  # the window a pilot earlier, after any restart
            start = step - pilot - q
            if start < schedule.last_move(k):
                return False
            earlier = samplers[k].get_chain(discard=start)[:q].reshape(-1, n_dim)
            return stationary(earlier, window[k][0].reshape(-1, n_dim))

        found, reference = stuck(
            [x.reshape(-1, n_dim) for x, _ in window],
            [lp.reshape(-1) for _, lp in window],
            references=[calm[k] and settled(k) for k in range(k_ens)],
            candidates=[
                calm[k]
                and schedule.restarts(k) < MAX_RESTARTS
                and step - q >= schedule.last_move(k)
                for k in range(k_ens)
            ],
        )
        for k in found:
            schedule.record(k, step, RESTARTED)
            last_fit[k] = None
            if transitions[k].surrogate is not None:
                transitions[k].surrogate = None
                _store_surrogate(backends[k], step, None)
        now = [k for k in found if samplers[k].iteration == step]  # replayed: the chain goes on
        if now:
            assert reference is not None
            x, lp = window[reference]
            centre = x.reshape(-1, n_dim)[np.argmax(lp.reshape(-1))]
            rng = np.random.default_rng(np.random.SeedSequence([int(seed), 2, int(step)]))
            restarted.update(zip(now, redraw(centre, len(now), rng), strict=True))
        for k in range(k_ens):
            if (
                k in found
                or not calm[k]
                or len(schedule.resets[k]) >= MAX_RESTARTS
                or step - q < schedule.last_move(k)
            ):
                continue
            x, lp = window[k]
            lost = strays(lp, n_dim)
            if not lost.size:
                continue
            schedule.record_reset(k, step, lost)
            if samplers[k].iteration == step:  # replayed: the chain goes on
                steps, kept = bulk_draws(lp, lost)
                rng = np.random.default_rng(np.random.SeedSequence([int(seed), 3, int(step), k]))
                pick = rng.choice(steps.size, lost.size)
                walkers = x[-1].copy()
                walkers[lost] = x[steps[pick], kept[pick]]
                restarted[k] = walkers

    if schedule is not None:  # a resumed run: the fits of the steps it has already made
        schedule.replay(done, fit, restart_stuck)
    for k, warm in enumerate(surrogates or ()):  # warm kernels, tried before they are used
        assert schedule is not None
        if warm is not None and passes_trial(k, 0, warm, (starts[k], checked(starts[k]))):
            schedule.record(k, 0, SETTLED)
            last_fit[k] = transitions[k].surrogate = warm

    def min_burn() -> int:
        return schedule.min_burn if schedule is not None else 0

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=max_steps, initial=min(done, max_steps), unit="step", desc="emcee")
    # A resumed run is checked where it stands only at a check point, as the original run was.
    at_check_point = done > 0 and (done % chunk == 0 or done >= max_steps)
    check = (
        _check(samplers, names, ensemble, min_burn=min_burn(), **thresholds)
        if at_check_point
        else None
    )
    try:
        while done < max_steps and not (check is not None and check.converged):
            target = min(max_steps, (done // chunk + 1) * chunk)
            next_fit = schedule.next_fit(done) if schedule is not None else None
            target = min(target, next_fit) if next_fit is not None else target
            jobs = {
                k: functools.partial(
                    sampler.run_mcmc,
                    starts[k] if sampler.iteration == 0 else restarted.pop(k, None),
                    target - sampler.iteration,
                    progress=False,
                    skip_initial_state_check=True,
                )
                for k, sampler in enumerate(samplers)
                if sampler.iteration < target
            }
            try:
                together.run(jobs)
            finally:
                for b in backends:
                    if b is not None:
                        b.flush()
            if bar is not None:
                bar.update(target - done)
            done = target
            if schedule is not None and done % pilot == 0:
                for k in schedule.due(done):
                    fit(k, done)
                restart_stuck(done)
            if done % chunk and done < max_steps:
                continue  # a surrogate fit, not a check point
            check = _check(samplers, names, ensemble, min_burn=min_burn(), **thresholds)
            if bar is None and report is not None:
                diag = check.diagnostics
                report(
                    f"sampling: step {done} of {max_steps}, tau {float(np.max(check.tau)):.0f}, "
                    f"nested R-hat {diag.get('max_nested_rhat', float('nan')):.3f}, "
                    f"min ESS {diag.get('min_ess_bulk', float('nan')):.0f}"
                    + (" (converged)" if check.converged else "")
                )
            if bar is not None:
                diag = check.diagnostics
                bar.set_postfix(
                    tau=f"{float(np.max(check.tau)):.0f}",
                    nrhat=f"{diag.get('max_nested_rhat', float('nan')):.3f}",
                    ess=f"{diag.get('min_ess_bulk', float('nan')):.0f}",
                )
    finally:
        if bar is not None:
            bar.close()

    # The loop ends at a check point: at or past max_steps (>= 1), or converged.
    assert check is not None
    acceptance = np.concatenate([s.acceptance_fraction for s in samplers])
    settings: dict[str, Any] = {"move_set": moves, "moves": [list(m) for m in MOVES]}
    if schedule is not None:
        plain = 1.0 - TRANSITION_WEIGHT
        settings["moves"] = [["SurrogateTransition", TRANSITION_WEIGHT]] + [
            [name, round(plain * weight, 6)] for name, weight in MOVES
        ]
        settings["pilot"] = int(pilot)
        settings["surrogates"] = [
            {
                **_surrogate_info(m, check.chains[ensemble == k], check.lp[ensemble == k]),
                "fits": [[step, outcome] for step, outcome in schedule.fits[k]],
                "walker_resets": [[step, walkers] for step, walkers in schedule.resets[k]],
                "trials": trials[k],
            }
            for k, m in enumerate(transitions)
        ]
    return SamplingResult(
        surrogates=tuple(m.surrogate for m in transitions) if schedule is not None else (),
        chains=check.chains,
        lp=check.lp,
        ensemble=ensemble,
        n_steps=check.n_steps,
        burn=check.burn,
        thin=check.thin,
        tau=check.tau,
        converged=check.converged,
        diagnostics=check.diagnostics,
        wall_s=time.perf_counter() - t0,
        acceptance=acceptance,
        names=names,
        seed=int(seed),
        settings={
            **settings,
            "max_steps": int(max_steps),
            "chunk": int(chunk),
            "min_ess": float(min_ess),
            "max_nested_rhat": float(max_nested_rhat),
        },
    )
