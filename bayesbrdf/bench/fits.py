"""``bench fits``: published analytic fits and our fitted models on the MERL reconstructions.

For every material of the 100 neural reconstructions (``nbrdf:``, :mod:`bayesbrdf.io.nbrdf`)
the benchmark scores, by the same metric on the same directions:

- the published fits of Löw et al. 2012 (ABC) and Bagher et al. 2012 (SGD), with their
  published parameters and the formulas they were fitted with
  (:mod:`bayesbrdf.physics.published`);
- for every run given (``runs=``: folders of ``bayesbrdf batch`` or ``fit --out`` runs, each
  ``*.nc`` a run of an ``nbrdf:`` source), the run's model at its MAP (``attrs["map"]``) and at
  its posterior mean, labelled by the run's model name (``lambert+ggx+diffraction``, ...), so
  any model the package can evaluate joins without code changes.

Metric (per material and model): ``log-RMSE = sqrt(mean((log(ρ_model + 1e-3) −
log(ρ_source + 1e-3))²))`` over every valid value (all three channels) of the selected
directions. Directions: the bin centres (θh, θd, φd) of the MERL 90×90×180 half-angle grid
whose incident and outgoing directions both have θ < 80° (at the bin centre), where the
reconstruction is valid (above the horizon, finite, >= 0; per channel); ``phi_step=K`` keeps
every K-th φd bin only (``quick``: :data:`QUICK_PHI_STEP`). No φd averaging: the models are
evaluated bin by bin, as the published fits were.

``fits.csv`` (one row per material × model × estimate, with whether the run converged and
whether it was a ``--quick`` run), ``fits.json`` (the medians and the share of materials
where each of our models is ≤ the better of the two published fits) and ``fits.png``
(:func:`bayesbrdf.plots.fits.plot_fits`) are written with ``out=``.
"""

import datetime
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bayesbrdf.core.atomic import output_folder, write_rows_csv
from bayesbrdf.core.errors import BadInput, WorkFailed
from bayesbrdf.core.versions import git_commit

__all__ = [
    "EPS",
    "FITS_COLUMNS",
    "MAX_THETA_DEG",
    "QUICK_MATERIALS",
    "QUICK_PHI_STEP",
    "RunModel",
    "bench_fits",
    "direction_grid",
    "log_rmse",
    "read_runs",
    "summarize_fits",
    "write_fits_csv",
]

#: The offset of the log in the metric.
EPS = 1e-3
#: Directions with θi or θo at or above this (degrees) are left out.
MAX_THETA_DEG = 80.0
#: Materials of ``quick`` (a metal, a plastic, a fabric), besides those of the runs given.
QUICK_MATERIALS = ("alum-bronze", "green-plastic", "blue-fabric")
#: ``quick`` keeps every this-th φd bin.
QUICK_PHI_STEP = 9
#: Columns of ``fits.csv``.
FITS_COLUMNS = (
    "material",
    "model",
    "estimate",
    "label",
    "log_rmse",
    "n_values",
    "converged",
    "quick_run",
    "n_steps",
    "run",
    "run_version",
    "commit",
)
_PUBLISHED_ESTIMATE = "published"


def log_rmse(model: np.ndarray, source: np.ndarray, mask: np.ndarray, eps: float = EPS) -> float:
    """``sqrt(mean((log(model + eps) − log(source + eps))²))`` over ``mask``.

    Raises
    ------
    WorkFailed
        When ``mask`` selects nothing or a model value there is negative or not finite.
    """
    m, s = np.asarray(model, dtype=float)[mask], np.asarray(source, dtype=float)[mask]
    if m.size == 0:
        raise WorkFailed("no valid value to score")
    if not np.all(np.isfinite(m)) or np.any(m < 0.0):
        raise WorkFailed(f"{int(np.sum(~np.isfinite(m) | (m < 0)))} model values are invalid")
    return float(np.sqrt(np.mean((np.log(m + eps) - np.log(s + eps)) ** 2)))


def direction_grid(
    convention: str = "centre", *, phi_step: int = 1
) -> tuple[np.ndarray, tuple[np.ndarray, ...], np.ndarray, np.ndarray]:
    """The benchmark's directions on the MERL grid.

    Parameters
    ----------
    convention : {"centre", "lower"}
        Bin angles (the reconstruction's convention).
    phi_step : int
        Keep every ``phi_step``-th φd bin.

    Returns
    -------
    tuple
        ``(flat, (theta_h, theta_d, phi_d), wi, wo)``: the flat indices of the kept bins into a
        (90, 90, 180) grid, their angles (radians) and unit vectors (n, 3), θi and θo < 80°.
    """
    from bayesbrdf.physics.geometry import bin_angles, half_diff_to_io

    th, td, pd = bin_angles(convention)
    grid = np.meshgrid(th, td, pd[::phi_step], indexing="ij")
    idx = np.meshgrid(
        np.arange(th.size), np.arange(td.size), np.arange(pd.size)[::phi_step], indexing="ij"
    )
    wi, wo = half_diff_to_io(*grid)
    cut = np.cos(np.radians(MAX_THETA_DEG))
    keep = (wi[..., 2] > cut) & (wo[..., 2] > cut)
    flat = np.ravel_multi_index(tuple(i[keep] for i in idx), (th.size, td.size, pd.size))
    return flat, tuple(g[keep] for g in grid), wi[keep], wo[keep]


@dataclass(frozen=True)
class RunModel:
    """What the benchmark needs of one run (read once, before any scoring).

    Attributes
    ----------
    path : pathlib.Path
    material : str
        The ``nbrdf:`` material.
    spec : ModelSpec
    estimates : dict of str to dict
        ``{"MAP": params, "posterior mean": params}``.
    converged : bool
    quick : bool
        Whether the run used the ``--quick`` sampler settings.
    n_steps : int
    version : str
        The bayesbrdf version that wrote it.
    """

    path: Path
    material: str
    spec: Any
    estimates: dict
    converged: bool
    quick: bool
    n_steps: int
    version: str


def _run_files(folders: Sequence[str | os.PathLike]) -> list[Path]:
    files: list[Path] = []
    for folder in folders:
        p = Path(folder)
        if not p.is_dir():
            what = "is not a folder" if p.exists() else "does not exist"
            raise BadInput(f"runs folder {p} {what}; give folders written by 'bayesbrdf batch'")
        try:
            found = sorted(q for q in p.glob("*.nc") if q.is_file())
        except OSError as e:
            raise BadInput(f"runs folder {p}: cannot list it ({e.strerror})") from None
        if not found:
            raise BadInput(
                f"runs folder {p} holds no .nc run file; give a folder written by "
                "'bayesbrdf batch --out' (or 'fit --out')"
            )
        files += found
    return files


def read_runs(folders: Sequence[str | os.PathLike]) -> tuple[list[RunModel], list[dict[str, str]]]:
    """Every run of ``folders``: :class:`RunModel` list, and the files left out (with why).

    Runs of other sources than ``nbrdf:`` are left out (listed); a file that is not a run, a
    model this version cannot evaluate or two runs of one material and model are bad input.

    Raises
    ------
    BadInput
        One line, naming the file.
    """
    from bayesbrdf.fitting import QUICK
    from bayesbrdf.inference.results import read_run, run_info
    from bayesbrdf.prediction import posterior_mean, run_spec

    runs: list[RunModel] = []
    skipped: list[dict[str, str]] = []
    seen: dict[tuple[str, str], Path] = {}
    for path in _run_files(folders):
        tree = read_run(path)
        info = run_info(tree)
        source = str(info.get("source", ""))
        if not source.startswith("nbrdf:"):
            skipped.append({"run": str(path), "reason": f"source {source!r} is not nbrdf:"})
            continue
        try:
            spec = run_spec(tree)
        except BadInput as e:
            raise BadInput(f"{path}: {e}") from None
        names = spec.parameter_names
        mean = dict(zip(names, map(float, posterior_mean(tree, names)), strict=True))
        map_ = info.get("map")
        if not isinstance(map_, dict) or any(n not in map_ for n in names):
            raise BadInput(f"{path}: the run has no MAP of every parameter (attrs['map'])")
        estimates = {"MAP": {n: float(map_[n]) for n in names}, "posterior mean": mean}
        for label, params in estimates.items():
            try:
                spec.check_parameters(params, where=f"{path} ({label})")
            except BadInput as e:
                raise BadInput(str(e)) from None
        material = source.split(":", 1)[1]
        key = (material, spec.name)
        if key in seen:
            raise BadInput(
                f"{path} and {seen[key]} both fit {source} with {spec.name}; give one of them"
            )
        seen[key] = path
        sampling = info.get("sampling") or {}
        options = info.get("options") or {}
        quick = all(options.get(k) == v for k, v in QUICK.items())
        runs.append(
            RunModel(
                path=path,
                material=material,
                spec=spec,
                estimates=estimates,
                converged=bool(sampling.get("converged", False)),
                quick=quick,
                n_steps=int(sampling.get("n_steps", 0) or 0),
                version=str(info.get("bayesbrdf_version", "")),
            )
        )
    return runs, skipped


def _check_published(
    tables: Mapping[str, tuple[str, Mapping[str, Any], Path]], materials: Sequence[str]
) -> None:
    for _key, (label, table, path) in tables.items():
        missing = [m for m in materials if m not in table]
        if missing:
            raise BadInput(
                f"{path}: no {label} fit for {len(missing)} of the {len(materials)} materials "
                f"({', '.join(missing[:4])}{', ...' if len(missing) > 4 else ''}); give the "
                "complete published table"
            )


def bench_fits(
    *,
    runs: Sequence[str | os.PathLike] = (),
    quick: bool = False,
    materials: Sequence[str] | None = None,
    abc_table: str | os.PathLike | None = None,
    sgd_table: str | os.PathLike | None = None,
    nbrdf_weights: str | os.PathLike | None = None,
    phi_step: int | None = None,
    out: str | os.PathLike | None = None,
    log: Callable[[str], None] | None = None,
    command: str = "",
) -> dict:
    """Score the published fits and the runs' models on the MERL reconstructions.

    Parameters
    ----------
    runs : sequence of path
        Folders of run files (``*.nc``); their ``nbrdf:`` runs are scored at the MAP and the
        posterior mean.
    quick : bool
        :data:`QUICK_MATERIALS` (plus the runs' materials) and every
        :data:`QUICK_PHI_STEP`-th φd bin, for tests.
    materials : sequence of str, optional
        Materials to score; default all reconstructions (quick: see above).
    abc_table, sgd_table : path, optional
        The published tables (default: under the data home,
        :data:`bayesbrdf.physics.published.ABC_TABLE` and ``SGD_TABLE``).
    nbrdf_weights : path, optional
        The reconstructions' weights (default: the data home's).
    phi_step : int, optional
        Score every ``phi_step``-th φd bin (default 1, every bin; quick
        :data:`QUICK_PHI_STEP`).
    out : path, optional
        Existing folder for ``fits.csv``, ``fits.json`` and ``fits.png``.
    log : callable, optional
        Told each material as it is scored.
    command : str
        The command line, recorded in the JSON.

    Returns
    -------
    dict
        ``rows`` (:data:`FITS_COLUMNS`), ``summary`` (per label: median, materials,
        converged runs, share ≤ the better published fit), the directions, the commit.

    Raises
    ------
    BadInput
        Before any scoring: an unreadable or empty runs folder, a file that is not a run, a
        published table that lacks a material, an unknown material, a missing output folder.
    """
    from bayesbrdf.core.data import get_data_home
    from bayesbrdf.io.nbrdf import nbrdf_names, nbrdf_weights_path, read_nbrdf
    from bayesbrdf.physics.lobes import evaluate
    from bayesbrdf.physics.published import ABC_TABLE, SGD_TABLE, read_abc_table, read_sgd_table

    t0 = time.perf_counter()
    if phi_step is None:
        phi_step = QUICK_PHI_STEP if quick else 1
    if isinstance(phi_step, bool) or not isinstance(phi_step, int) or not 1 <= phi_step <= 180:
        raise BadInput(f"phi_step must be an integer from 1 to 180, got {phi_step!r}")
    folder = output_folder(out)
    weights = nbrdf_weights_path(nbrdf_weights)
    known = nbrdf_names(weights)
    run_models, skipped = read_runs(runs)
    if materials is None:
        base = list(QUICK_MATERIALS) if quick else list(known)
        materials = base + sorted({r.material for r in run_models} - set(base))
    materials = list(dict.fromkeys(materials))
    unknown = [m for m in materials if m not in known]
    if unknown:
        raise BadInput(f"unknown nbrdf material {unknown[0]!r}; {len(known)} in {weights}")
    abc_path = Path(abc_table) if abc_table else get_data_home() / ABC_TABLE
    sgd_path = Path(sgd_table) if sgd_table else get_data_home() / SGD_TABLE
    tables: dict[str, tuple[str, Mapping[str, Any], Path]] = {
        "abc": ("ABC (Löw 2012)", read_abc_table(abc_path), abc_path),
        "sgd": ("SGD (Bagher 2012)", read_sgd_table(sgd_path), sgd_path),
    }
    _check_published(tables, materials)
    outside = [str(r.path) for r in run_models if r.material not in materials]
    commit = git_commit()
    if log is not None:  # every check passed: say what will be scored
        for r in run_models:
            state = "converged" if r.converged else "NOT converged"
            log(f"run {r.path.name}: nbrdf:{r.material}, {r.spec.name}, {state}")
        for item in skipped:
            log(f"left out {item['run']}: {item['reason']}")

    flat, (th, td, pd), wi, wo = direction_grid("centre", phi_step=phi_step)
    rows: list[dict[str, Any]] = []
    for k, material in enumerate(materials):
        table = read_nbrdf(material, weights=weights)
        src = table.values.reshape(-1, 3)[flat]
        mask = table.mask.reshape(-1, 3)[flat]
        n_values = int(mask.sum())
        scored: list[tuple[str, str, float, RunModel | None]] = []
        for label, fits, _path in tables.values():
            rho = fits[material].evaluate(wi, wo)
            scored.append((label, _PUBLISHED_ESTIMATE, log_rmse(rho, src, mask), None))
        for rm in run_models:
            if rm.material != material:
                continue
            for estimate, params in rm.estimates.items():
                rho = evaluate(rm.spec, params, th, td, pd)
                scored.append((rm.spec.name, estimate, log_rmse(rho, src, mask), rm))
        for model, estimate, value, src_run in scored:
            rows.append(
                {
                    "material": material,
                    "model": model,
                    "estimate": estimate,
                    "label": model if src_run is None else f"{model} ({estimate})",
                    "log_rmse": value,
                    "n_values": n_values,
                    "converged": "" if src_run is None else bool(src_run.converged),
                    "quick_run": "" if src_run is None else bool(src_run.quick),
                    "n_steps": "" if src_run is None else src_run.n_steps,
                    "run": "" if src_run is None else src_run.path.name,
                    "run_version": "" if src_run is None else src_run.version,
                    "commit": commit,
                }
            )
        if log is not None:
            text = ", ".join(f"{w['label']} {w['log_rmse']:.3f}" for w in rows[-len(scored) :])
            log(f"[{k + 1}/{len(materials)}] {material}: log-RMSE {text}")

    result: dict[str, Any] = {
        "metric": "sqrt(mean((log(rho_model + 1e-3) - log(rho_source + 1e-3))^2)) over every "
        "valid value (R, G, B) of the directions",
        "directions": (
            f"MERL bin centres (theta_h, theta_d, phi_d) of the 90x90x180 grid with theta_i, "
            f"theta_o < {MAX_THETA_DEG:g} deg at the bin centre"
            + (f", every {phi_step}-th phi_d bin" if phi_step > 1 else ", every bin")
            + f" ({flat.size} bins), where the reconstruction is valid (per channel)"
        ),
        "n_bins": int(flat.size),
        "phi_step": phi_step,
        "quick": bool(quick),
        "materials": materials,
        "n_materials": len(materials),
        "published": {key: str(path) for key, (_, _, path) in tables.items()},
        "runs": [str(r.path) for r in run_models],
        "skipped_runs": skipped,
        "runs_outside_materials": outside,
        "summary": summarize_fits(rows),
        "commit": commit,
        "command": command,
        "created_at": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "wall_s": time.perf_counter() - t0,
        "rows": rows,
    }
    if folder is not None:
        files = {
            "csv": folder / "fits.csv",
            "json": folder / "fits.json",
            "png": folder / "fits.png",
        }
        write_fits_csv(files["csv"], result)
        from bayesbrdf.plots import plot_fits, save_figure

        save_figure(plot_fits(rows), files["png"], dpi=80)
        result["files"] = {k: str(v) for k, v in files.items()}
    return result


def summarize_fits(rows: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per label: median log-RMSE, materials, converged runs, share ≤ the better published.

    The share of a run's label is over the materials that label was scored on: the share
    whose log-RMSE is ≤ ``min(ABC, SGD)`` of the same material.
    """
    best: dict[str, float] = {}
    for row in rows:
        if row["estimate"] == _PUBLISHED_ESTIMATE:
            m = str(row["material"])
            best[m] = min(best.get(m, np.inf), float(row["log_rmse"]))
    labels = list(dict.fromkeys(str(r["label"]) for r in rows))
    out: dict[str, dict[str, Any]] = {}
    for label in labels:
        mine = [r for r in rows if r["label"] == label]
        values = np.array([float(r["log_rmse"]) for r in mine])
        entry: dict[str, Any] = {
            "model": mine[0]["model"],
            "estimate": mine[0]["estimate"],
            "median_log_rmse": float(np.median(values)),
            "n_materials": len(mine),
        }
        if mine[0]["estimate"] != _PUBLISHED_ESTIMATE:
            le = [float(r["log_rmse"]) <= best[str(r["material"])] for r in mine]
            entry["share_le_better_published"] = float(np.mean(le))
            entry["n_converged"] = int(sum(bool(r["converged"]) for r in mine))
            entry["n_quick_runs"] = int(sum(bool(r["quick_run"]) for r in mine))
            entry["median_better_published_same_materials"] = float(
                np.median([best[str(r["material"])] for r in mine])
            )
        out[label] = entry
    return out


def write_fits_csv(path: str | os.PathLike, result: Mapping[str, Any]) -> Path:
    """``fits.csv`` (atomically): ``#`` comments, then one row per material × model × estimate."""
    path = Path(path)
    n_runs = len(result["runs"])
    unconverged = sorted(
        {r["run"] for r in result["rows"] if r["run"] and not r["converged"]}
    )  # fmt: skip
    header = [
        "bayesbrdf bench fits: published fits (ABC Löw 2012, SGD Bagher 2012) and fitted runs "
        "(MAP, posterior mean) on the MERL neural reconstructions",
        f"metric: log-RMSE = {result['metric']}",
        f"directions: {result['directions']}",
        f"commit {result['commit']}; {n_runs} runs; converged = the run's convergence rule "
        "(nested R-hat and ESS); quick_run = sampled with the --quick settings",
        (
            f"{len(unconverged)} of {n_runs} runs did NOT converge: their rows are not "
            "posterior results, only what a short run gives"
            if unconverged
            else "every run converged"
        ),
    ]
    if result.get("command"):
        header.append(f"command: {result['command']}")
    rows = ({k: _fmt(row[k]) for k in FITS_COLUMNS} for row in result["rows"])
    return write_rows_csv(path, FITS_COLUMNS, rows, comments=header)


def _fmt(v: Any) -> Any:
    if isinstance(v, bool):
        return int(v)
    return f"{v:.6g}" if isinstance(v, float) else v
