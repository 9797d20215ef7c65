"""Posterior summaries of many sources × models, on a local pool or a dask cluster (DESIGN §8, §10).

A batch is a list of :class:`Task` (one source, one model, fit options with the task's own
seed). :func:`run_batch` runs them through an :class:`~bayesbrdf.batch.executors.Executor` and keeps
its output folder consistent at every moment:

- ``NAME.nc``: the run of each finished task (:func:`safe_name`), written atomically, with a
  ``batch`` attribute holding the task's settings fingerprint and its summary rows;
- ``summary.csv``: tidy, one row per source × model × parameter (:data:`SUMMARY_COLUMNS`;
  ``truth`` filled for synthetic sources), in task order;
- ``errors.csv``: source, model and the one-line error of each failed task;
- ``batch.json``: versions, settings, executor, counts and every task's status, seed and wall
  time.

The three tables are rewritten (atomically) after every finished task, so a killed batch leaves
complete files that agree with the runs present. A rerun skips every task whose ``.nc`` reads
back (:func:`bayesbrdf.inference.results.read_run`) with the same fingerprint, unless
``force``. A failing task (bad file, failed fit, dead worker) is recorded and never stops the
others.

Seeds. A task's seed is drawn from ``numpy.random.SeedSequence([seed, *h])``, ``h`` a SHA-256
of the source (absolute path for files) and the model options (:func:`task_seed`): a task gets
the same seed whatever the executor, the order or the other tasks, so its numbers are the same
too (every worker fits on one thread).

Sources (:func:`expand_sources`): paths, globs, folders (their ``*.binary``), ``nbrdf:NAME``,
``nbrdf:all``, ``synthetic:PRESET``, ``synthetic:all`` (fnmatch patterns after either prefix
too) and ``@LIST`` (a text file, one source a line, ``#`` comments; relative paths are
relative to the list's folder).
"""

import contextlib
import csv
import dataclasses
import datetime
import fnmatch
import glob
import hashlib
import json
import math
import os
import re
import sys
import tempfile
import time
import traceback
import uuid
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import bayesbrdf
from bayesbrdf.core.atomic import atomic_path
from bayesbrdf.core.errors import BadInput

if TYPE_CHECKING:
    from bayesbrdf.batch.executors import Executor
    from bayesbrdf.fitting import FitOptions
    from bayesbrdf.physics.model import ModelSpec

__all__ = [
    "BATCH_FORMAT",
    "ERROR_COLUMNS",
    "SUMMARY_COLUMNS",
    "WAVELENGTH_COLUMNS",
    "BatchResult",
    "SourceOptions",
    "Task",
    "TaskOutcome",
    "expand_sources",
    "make_tasks",
    "read_summary",
    "run_batch",
    "run_task",
    "safe_name",
    "source_key",
    "task_seed",
    "wavelength_columns",
]

#: Version of the batch layout (part of every fingerprint).
BATCH_FORMAT = 1
#: Columns of ``summary.csv``.
SUMMARY_COLUMNS = (
    "source",
    "model",
    "parameter",
    "mean",
    "sd",
    "hdi_low",
    "hdi_high",
    "ess_bulk",
    "r_hat",
    "nested_r_hat",
    "converged",
    "truth",
)
#: Columns added to ``summary.csv`` with ``--wavelength`` (the source's verdict, DESIGN §7).
WAVELENGTH_COLUMNS = (
    "wavelength_verdict",
    "wavelength_elpd_H_lambda",
    "wavelength_elpd_H_0",
    "wavelength_elpd_H_free",
    "wavelength_bR_over_bG",
    "wavelength_bB_over_bG",
    "wavelength_n_diffraction_cells",
)
#: Columns of ``errors.csv``.
ERROR_COLUMNS = ("source", "model", "error")
#: Attempts of a task whose worker process died (a crash takes the whole local pool down).
MAX_ATTEMPTS = 3
_NUMERIC = ("mean", "sd", "hdi_low", "hdi_high", "ess_bulk", "r_hat", "nested_r_hat")
_TOKEN_FILE = ".batch-token"
_LOCK_FILE = ".batch.lock"
_PREFIXES = ("nbrdf:", "synthetic:")
_GLOB_CHARS = re.compile(r"[*?\[]")


# ---- sources ----------------------------------------------------------------------------------


def source_key(source: str) -> str:
    """A source's identity: prefixed sources as written, files by absolute path."""
    if source.startswith(_PREFIXES):
        return source
    return os.path.abspath(source)


def _match_names(prefix: str, pattern: str, names: Sequence[str], what: str) -> list[str]:
    if pattern == "all":
        return [f"{prefix}{n}" for n in names]
    if _GLOB_CHARS.search(pattern):
        hits = [n for n in names if fnmatch.fnmatchcase(n, pattern)]
        if not hits:
            raise BadInput(f"{prefix}{pattern}: no {what} matches the pattern")
        return [f"{prefix}{n}" for n in hits]
    if pattern not in names:
        import difflib

        close = difflib.get_close_matches(pattern, names, n=4, cutoff=0.6)
        hint = f"close matches: {', '.join(close)}" if close else f"{len(names)} known"
        raise BadInput(f"{prefix}{pattern}: unknown {what} ({hint}; {prefix}all for all)")
    return [f"{prefix}{pattern}"]


def _expand_path(spec: str) -> list[str]:
    if _GLOB_CHARS.search(spec):
        hits = sorted(p for p in glob.glob(spec, recursive=True) if os.path.isfile(p))
        if not hits:
            raise BadInput(f"{spec}: no file matches the pattern")
        return hits
    if os.path.isdir(spec):
        hits = sorted(str(p) for p in Path(spec).glob("*.binary") if p.is_file())
        if not hits:
            raise BadInput(f"{spec}: folder holds no .binary file")
        return hits
    if not os.path.exists(spec):
        raise BadInput(
            f"{spec}: no such file; a source is a MERL .binary path, a glob, a folder, "
            "nbrdf:NAME, synthetic:PRESET or @LIST"
        )
    return [spec]


def expand_sources(
    specs: Sequence[str], *, nbrdf_weights: str | os.PathLike | None = None
) -> list[str]:
    """Expand source arguments into a list of distinct sources, in order.

    Parameters
    ----------
    specs : sequence of str
        Paths, globs, folders, ``nbrdf:NAME|PATTERN|all``, ``synthetic:PRESET|PATTERN|all``
        and ``@LIST`` files.
    nbrdf_weights : path, optional
        Weights file of ``nbrdf:`` names (default through ``BAYESBRDF_DATA``).

    Returns
    -------
    list of str
        Sources for :func:`bayesbrdf.io.sources.open_source`; duplicates (same
        :func:`source_key`) dropped.

    Raises
    ------
    BadInput
        A name, file, pattern or list that matches nothing, or no source at all.
    """
    cache: dict[str, list[str]] = {}

    def names(prefix: str) -> list[str]:
        if prefix not in cache:
            if prefix == "nbrdf:":
                from bayesbrdf.io.nbrdf import nbrdf_names, nbrdf_weights_path

                cache[prefix] = nbrdf_names(nbrdf_weights_path(nbrdf_weights))
            else:
                from bayesbrdf.io.synthetic import PRESETS

                cache[prefix] = list(PRESETS)
        return cache[prefix]

    def expand(spec: str, depth: int) -> list[str]:
        spec = spec.strip()
        if not spec:
            raise BadInput("empty source; give a path, nbrdf:NAME, synthetic:PRESET or @LIST")
        if spec.startswith("@"):
            return expand_list(spec[1:], depth)
        for prefix, what in (("nbrdf:", "neural-BRDF material"), ("synthetic:", "preset")):
            if spec.startswith(prefix):
                pattern = spec[len(prefix) :]
                if not pattern:
                    raise BadInput(f"{spec!r}: no name after {prefix}")
                return _match_names(prefix, pattern, names(prefix), what)
        return _expand_path(spec)

    def expand_list(path: str, depth: int) -> list[str]:
        if depth > 4:
            raise BadInput(f"@{path}: source lists nested more than 4 deep")
        p = Path(path)
        try:
            lines = p.read_text(encoding="utf-8").splitlines()
        except (OSError, UnicodeDecodeError) as e:
            reason = getattr(e, "strerror", None) or type(e).__name__
            raise BadInput(f"@{path}: cannot read the source list ({reason})") from None
        out = []
        for line in lines:
            entry = line.split("#", 1)[0].strip() if not line.lstrip().startswith("@") else line
            entry = entry.strip()
            if not entry:
                continue
            if not entry.startswith((*_PREFIXES, "@")) and not os.path.isabs(entry):
                entry = os.path.normpath(os.path.join(p.parent, entry))
            out += expand(entry, depth + 1)
        if not out:
            raise BadInput(f"@{path}: the source list names no source")
        return out

    seen: set[str] = set()
    result = []
    for spec in specs:
        for source in expand(spec, 0):
            key = source_key(source)
            if key not in seen:
                seen.add(key)
                result.append(source)
    if not result:
        raise BadInput("no sources matched; give paths, nbrdf:NAME, synthetic:PRESET or @LIST")
    return result


# ---- tasks ------------------------------------------------------------------------------------


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._+-]+", "-", text).strip("-.") or "x"


def safe_name(source: str, model: str) -> str:
    """The file stem of a (source, model) task: ``nbrdf-brass__lambert+ggx``.

    Files are named by their stem and 8 hex digits of their absolute path, so two files of the
    same name in different folders never share a run.
    """
    if source.startswith(_PREFIXES):
        prefix, name = source.split(":", 1)
        stem = f"{prefix}-{name}"
    else:
        digest = hashlib.sha256(source_key(source).encode()).hexdigest()[:8]
        stem = f"{Path(source).stem}-{digest}"
    return f"{_slug(stem)}__{_slug(model)}"


def task_seed(seed: int, source: str, model_key: str) -> int:
    """The seed of one task, from the batch seed, the source and the model.

    Parameters
    ----------
    seed : int
        ``--seed`` of the batch.
    source : str
        The source (identified by :func:`source_key`).
    model_key : str
        What identifies the model (the JSON of its options).

    Returns
    -------
    int
        In [0, 2**32): ``SeedSequence([seed, *sha256 words]).generate_state(1)``.
    """
    import numpy as np

    digest = hashlib.sha256(f"{source_key(source)}\0{model_key}".encode()).digest()
    words = [int.from_bytes(digest[i : i + 4], "little") for i in range(0, 16, 4)]
    ss = np.random.SeedSequence([int(seed), *words])
    return int(ss.generate_state(1, dtype=np.uint32)[0])


@dataclass(frozen=True)
class SourceOptions:
    """How sources are opened (the common options of the command line)."""

    nbrdf_weights: str | None = None
    synthetic_noise: float | None = None
    synthetic_seed: int | None = None
    allow_nonfinite: bool = False
    convention: str = "centre"


@dataclass(frozen=True)
class Task:
    """One unit of a batch: fit ``spec`` to ``source`` with ``options``.

    Attributes
    ----------
    source : str
        As given to :func:`bayesbrdf.io.sources.open_source`.
    model : str
        The model's label (its ``+``-joined name as asked, ``auto`` included).
    spec : ModelSpec
        The model.
    options : FitOptions
        With the task's own seed; no progress bar, no backend.
    source_options : SourceOptions
    name : str
        File stem of the run (:func:`safe_name`).
    fingerprint : str
        SHA-256 of everything the result depends on (source, model, options, priors file
        contents, source options, :data:`BATCH_FORMAT`).
    kind : str
        ``"fit"`` (a posterior run, ``NAME.nc``) or ``"wavelength"`` (the verdict of DESIGN §7
        for the source, three fits of ``spec``'s base model compared by LOO, ``NAME.json``).
    """

    source: str
    model: str
    spec: "ModelSpec"
    options: "FitOptions"
    source_options: SourceOptions
    name: str
    fingerprint: str
    kind: str = "fit"

    @property
    def seed(self) -> int:
        """The task's seed."""
        return int(self.options.seed)

    @property
    def filename(self) -> str:
        """The result's file name in the batch folder."""
        return f"{self.name}{'.nc' if self.kind == 'fit' else '.json'}"


def _file_sha256(path: str | None) -> str | None:
    if path is None:
        return None
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError as e:
        raise BadInput(f"priors file {path}: {e.strerror or type(e).__name__}") from None


def _fit_dict(options: "FitOptions") -> dict:
    fit = asdict(options)
    for k in ("progress", "backend", "resume", "priors"):
        fit.pop(k)
    return fit


def make_tasks(
    sources: Sequence[str],
    specs: Sequence["ModelSpec"],
    options: "FitOptions",
    source_options: SourceOptions = SourceOptions(),
    *,
    wavelength_base: "ModelSpec | None" = None,
    wavelength_options: "FitOptions | None" = None,
) -> list[Task]:
    """Tasks for every source × model, in that order, each with its seed (:func:`task_seed`).

    Parameters
    ----------
    sources : sequence of str
        From :func:`expand_sources`.
    specs : sequence of ModelSpec
        Models (duplicates dropped).
    options : FitOptions
        Common fit options; ``options.seed`` is the batch seed.
    source_options : SourceOptions
    wavelength_base : ModelSpec, optional
        Also a wavelength-consistency task per source (after its fits), on this base model
        (:func:`bayesbrdf.wavelength.hypothesis_specs`).
    wavelength_options : FitOptions, optional
        Its sampling options (default ``options``); the seed is the batch seed.

    Raises
    ------
    BadInput
        Two models or sources with the same file name, or an unreadable priors file.
    """
    priors_sha = _file_sha256(options.priors)
    unique_specs = list(dict.fromkeys(specs))
    jobs: list[tuple[str, str, ModelSpec, FitOptions, str]] = []
    for source in sources:
        jobs += [(source, "fit", spec, options, spec.name) for spec in unique_specs]
        if wavelength_base is not None:
            wl_options = wavelength_options or options
            jobs.append((source, "wavelength", wavelength_base, wl_options, "wavelength"))
    tasks: list[Task] = []
    names: dict[str, str] = {}
    for source, kind, spec, opts, label in jobs:
        model_dict = spec.to_dict()
        model_key = json.dumps(model_dict, sort_keys=True)
        if kind != "fit":
            model_key = f"{kind}:{model_key}"
        seed = task_seed(options.seed, source, model_key)
        opts = dataclasses.replace(opts, seed=seed, progress=False, backend=None, resume=False)
        fingerprint = _sha256_json(
            {
                "format": BATCH_FORMAT,
                "kind": kind,
                "source": source_key(source),
                "model": model_dict,
                "fit": _fit_dict(opts),
                "priors_sha256": priors_sha,
                "source_options": asdict(source_options),
            }
        )
        name = safe_name(source, label)
        if name in names:
            raise BadInput(
                f"{source} with {label} and {names[name]} would share the result file "
                f"{name}; give each model once"
            )
        names[name] = f"{source} with {label}"
        tasks.append(Task(source, label, spec, opts, source_options, name, fingerprint, kind))
    return tasks


def _sha256_json(value: Any) -> str:
    return hashlib.sha256(json.dumps(value, sort_keys=True).encode()).hexdigest()


# ---- the work of one task (runs in a worker) --------------------------------------------------


@dataclass
class TaskOutcome:
    """What a task reports back (and what a resumed batch reads from a run file).

    Attributes
    ----------
    name : str
        The task's :attr:`Task.name`.
    ok : bool
    rows : list of dict
        Summary rows (:data:`SUMMARY_COLUMNS`).
    error : str or None
        One line, when not ``ok``.
    traceback : str or None
    wall_s : float
        Wall time of the task in the worker (open, fit, summary), as stored in the result;
        ``info["write_s"]`` is the time it took to write it.
    worker : dict
        Host, pid and thread settings of the worker.
    written : bool
        Whether the worker wrote the run file itself (shared folder).
    payload : bytes or None
        The run file's bytes when the worker could not see the output folder.
    info : dict
        Extra facts for the manifest (fitted model, converged, steps).
    """

    name: str
    ok: bool
    rows: list = field(default_factory=list)
    error: str | None = None
    traceback: str | None = None
    wall_s: float = 0.0
    worker: dict = field(default_factory=dict)
    written: bool = False
    payload: bytes | None = None
    info: dict = field(default_factory=dict)


def _one_line(e: BaseException) -> str:
    text = " ".join(str(e).split())
    if isinstance(e, BadInput):
        return text or "bad input"
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def _finite_or_none(x: Any) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def summary_rows(task: Task, run) -> tuple[list[dict], dict]:
    """The summary rows of a run and a few facts about it (converged, fitted model, steps)."""
    from bayesbrdf.inference.results import run_info, summarize

    info = run_info(run)
    params = summarize(run)
    truth = (info.get("truth") or {}).get("parameters") or {}
    sampling = info.get("sampling") or {}
    converged = bool(sampling.get("converged", False))
    rows = []
    for name, p in params.items():
        row: dict[str, Any] = {"source": task.source, "model": task.model, "parameter": name}
        for k in _NUMERIC:
            v = p.get(k)
            row[k] = float("nan") if v is None and k != "nested_r_hat" else v
        row["converged"] = converged
        row["truth"] = truth.get(name)
        rows.append(row)
    facts = {
        "fitted_model": (info.get("model") or {}).get("model"),
        "converged": converged,
        "n_steps": sampling.get("n_steps"),
        "fit_wall_s": (info.get("timings") or {}).get("wall_s"),
    }
    return rows, facts


def _rows_to_json(rows: list[dict]) -> list[dict]:
    """Rows with non-finite numbers as the strings ``"nan"``, ``"inf"``, ``"-inf"``."""
    return [
        {k: (repr(v) if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()}
        for r in rows
    ]


def _rows_from_json(rows: list[dict]) -> list[dict]:
    out = []
    for r in rows:
        row = dict(r)
        for k in (*_NUMERIC, "truth"):
            v = row.get(k)
            if v == "nan":
                row[k] = float("nan")
            elif isinstance(v, str):
                row[k] = float(v)
        out.append(row)
    return out


def _set_json_attr(run, key: str, value: Any) -> None:
    """Add a JSON-encoded root attribute the way :func:`run_info` decodes it."""
    encoded = json.loads(run.attrs.get("json_attrs", "[]"))
    run.attrs[key] = json.dumps(value, allow_nan=False)
    if key not in encoded:
        encoded.append(key)
    run.attrs["json_attrs"] = json.dumps(encoded)


def _batch_attr(task: Task, rows: list[dict], facts: dict, wall_s: float) -> dict:
    return {
        "format": BATCH_FORMAT,
        "kind": task.kind,
        "fingerprint": task.fingerprint,
        "source": task.source,
        "model": task.model,
        "seed": task.seed,
        "rows": _rows_to_json(rows),
        "facts": facts,
        "wall_s": wall_s,
    }


def _wavelength(task: Task, table) -> tuple[list, dict, dict]:
    """Run the wavelength test; return (no rows, its facts, the JSON document to write)."""
    from bayesbrdf.wavelength import wavelength_test

    result = wavelength_test(table, task.spec, task.options, name=task.source)
    summary = result.summary
    facts = {
        "fitted_model": task.spec.name,
        "converged": all((summary.get("converged") or {}).values()),
        "wavelength": wavelength_columns(summary),
    }
    return [], facts, {"batch": _batch_attr(task, [], facts, 0.0), "summary": summary}


def wavelength_columns(summary: dict) -> dict:
    """The :data:`WAVELENGTH_COLUMNS` of a wavelength-test summary."""
    elpd = summary.get("elpd") or {}
    ratios = summary.get("ratios") or {}

    def get(d: dict, *keys):
        for k in keys:
            if not isinstance(d, dict) or k not in d:
                return None
            d = d[k]
        return _finite_or_none(d)

    return {
        "wavelength_verdict": summary.get("verdict"),
        "wavelength_elpd_H_lambda": get(elpd, "H_lambda", "elpd"),
        "wavelength_elpd_H_0": get(elpd, "H_0", "elpd"),
        "wavelength_elpd_H_free": get(elpd, "H_free", "elpd"),
        "wavelength_bR_over_bG": get(ratios, "b_R/b_G", "mean"),
        "wavelength_bB_over_bG": get(ratios, "b_B/b_G", "mean"),
        "wavelength_n_diffraction_cells": summary.get("n_diffraction_cells"),
    }


def _shares_folder(out_path: Path, token: str) -> bool:
    try:
        return (out_path.parent / _TOKEN_FILE).read_text() == token
    except OSError:
        return False


def run_task(task: Task, out_path: str, token: str) -> TaskOutcome:
    """Open the source, fit, summarise and write the run (in a worker; never raises).

    Parameters
    ----------
    task : Task
    out_path : str
        Where the run goes. The worker writes it (atomically) itself when it sees the batch's
        folder (its token file holds ``token``); otherwise it returns the file's bytes.
    token : str
        The batch's token.
    """
    from bayesbrdf.batch.executors import single_threaded, worker_info

    t0 = time.perf_counter()
    try:
        single_threaded()
        from bayesbrdf.fitting import fit_table
        from bayesbrdf.inference.results import write_run
        from bayesbrdf.io.sources import open_source

        so = task.source_options
        table = open_source(
            task.source,
            nbrdf_weights=so.nbrdf_weights,
            synthetic_noise=so.synthetic_noise,
            synthetic_seed=so.synthetic_seed,
            allow_nonfinite=so.allow_nonfinite,
            convention=so.convention,
        )
        out = Path(out_path)
        payload = None
        written = _shares_folder(out, token)
        if task.kind == "wavelength":
            rows, facts, doc = _wavelength(task, table)
            wall = time.perf_counter() - t0
            doc["batch"]["wall_s"] = wall
            data = (json.dumps(_jsonable(doc), indent=1, allow_nan=False) + "\n").encode()
            if written:
                with atomic_path(out) as tmp:
                    tmp.write_bytes(data)
            else:
                payload = data
        else:
            fit = fit_table(table, task.spec, task.options)
            rows, facts = summary_rows(task, fit.run)
            wall = time.perf_counter() - t0
            _set_json_attr(fit.run, "batch", _batch_attr(task, rows, facts, wall))
            if written:
                write_run(out, fit.run)
            else:
                with tempfile.TemporaryDirectory() as tmp:
                    local = write_run(Path(tmp) / out.name, fit.run)
                    payload = local.read_bytes()
        return TaskOutcome(
            task.name,
            True,
            rows=rows,
            wall_s=wall,
            worker=worker_info(),
            written=written,
            payload=payload,
            info=facts | {"write_s": time.perf_counter() - t0 - wall},
        )
    except Exception as e:  # a failing task is recorded, never raised
        return TaskOutcome(
            task.name,
            False,
            error=_one_line(e),
            traceback=traceback.format_exc(limit=20),
            wall_s=time.perf_counter() - t0,
            worker=worker_info(),
        )


# ---- the batch (runs in the client) -----------------------------------------------------------


@dataclass
class BatchResult:
    """What :func:`run_batch` did.

    Attributes
    ----------
    out_dir : pathlib.Path
    n_tasks : int
    done : list of str
        Names of the tasks complete now (computed or skipped).
    skipped : list of str
        Of those, the ones whose run was already there.
    failed : list of str
    elapsed_s : float
    nonfinite : list of str
        Tasks whose summary holds a NaN or infinite statistic.
    errors : dict
        Failed task name -> its one-line error.
    """

    out_dir: Path
    n_tasks: int
    done: list
    skipped: list
    failed: list
    elapsed_s: float
    nonfinite: list
    errors: dict = field(default_factory=dict)

    @property
    def summary_path(self) -> Path:
        """``DIR/summary.csv``."""
        return self.out_dir / "summary.csv"

    @property
    def errors_path(self) -> Path:
        """``DIR/errors.csv``."""
        return self.out_dir / "errors.csv"

    @property
    def manifest_path(self) -> Path:
        """``DIR/batch.json``."""
        return self.out_dir / "batch.json"


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "True" if v else "False"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _write_csv(path: Path, columns: Sequence[str], rows: Iterable[dict]) -> None:
    with atomic_path(path) as tmp, open(tmp, "w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(columns)
        for r in rows:
            writer.writerow([_cell(r.get(c)) for c in columns])


def read_summary(path: str | os.PathLike) -> list[dict]:
    """Read a ``summary.csv`` back: numbers as float (NaN for ``nan``), empty as None."""
    out = []
    with open(path, newline="", encoding="utf-8") as fh:
        for r in csv.DictReader(fh):
            row: dict[str, Any] = dict(r)
            for k in (*_NUMERIC, "truth"):
                if k in row:
                    row[k] = None if row[k] == "" else float(row[k])
            if "converged" in row:
                row["converged"] = row["converged"] == "True"
            out.append(row)
    return out


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if hasattr(v, "item") and not isinstance(v, str | bytes):
        return _jsonable(v.item())
    return v


def _versions() -> dict[str, str]:
    from importlib import metadata

    out = {"bayesbrdf": bayesbrdf.__version__, "python": sys.version.split()[0]}
    for pkg in (
        "numpy",
        "scipy",
        "numba",
        "emcee",
        "arviz-base",
        "arviz-stats",
        "xarray",
        "h5netcdf",
        "dask",
        "distributed",
        "tqdm",
    ):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "absent"
    return out


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def _has_nonfinite(rows: list[dict]) -> bool:
    return any(
        isinstance(r.get(k), float) and not math.isfinite(r[k])
        for r in rows
        for k in _NUMERIC
        if r.get(k) is not None
    )


@contextlib.contextmanager
def _folder_lock(out_dir: Path):
    import fcntl

    fh = open(out_dir / _LOCK_FILE, "a")
    try:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise BadInput(
                f"{out_dir}: another batch is writing into this folder; wait for it or give "
                "another --out"
            ) from None
        yield
    finally:
        fh.close()


def _reuse(task: Task, path: Path) -> tuple[TaskOutcome | None, str]:
    """A finished task's outcome from its result file, or None and why it must run."""
    from bayesbrdf.inference.results import read_run, run_info

    if not path.exists():
        return None, "new"
    try:
        if task.kind == "fit":
            batch = run_info(read_run(path)).get("batch") or {}
        else:
            batch = json.loads(path.read_text(encoding="utf-8")).get("batch") or {}
    except (BadInput, OSError, ValueError, AttributeError):
        return None, "unreadable"
    if batch.get("fingerprint") != task.fingerprint:
        return None, "settings changed"
    outcome = TaskOutcome(
        task.name,
        True,
        rows=_rows_from_json(batch.get("rows") or []),
        wall_s=float(batch.get("wall_s") or 0.0),
        written=True,
        info=batch.get("facts") or {},
    )
    return outcome, "complete"


class _State:
    """Everything the output files are made from."""

    def __init__(
        self, tasks: list[Task], out_dir: Path, settings: dict, executor_info: dict[str, Any]
    ) -> None:
        self.tasks = tasks
        self.out_dir = out_dir
        self.settings = settings
        self.executor = executor_info
        self.outcomes: dict[str, TaskOutcome] = {}
        self.status = {t.name: "pending" for t in tasks}
        self.reason: dict[str, str] = {}
        self.attempts = {t.name: 0 for t in tasks}
        self.created = _now()
        self.t0 = time.perf_counter()
        self.versions = _versions()

    def write(self, state: str) -> None:
        rows, errors, verdicts = [], [], {}
        for t in self.tasks:
            o = self.outcomes.get(t.name)
            if o is None:
                continue
            if not o.ok:
                errors.append({"source": t.source, "model": t.model, "error": o.error})
            elif t.kind == "wavelength":
                verdicts[t.source] = o.info.get("wavelength") or {}
            else:
                rows += o.rows
        columns: tuple[str, ...] = SUMMARY_COLUMNS
        if any(t.kind == "wavelength" for t in self.tasks):
            columns = (*SUMMARY_COLUMNS, *WAVELENGTH_COLUMNS)
            rows = [r | verdicts.get(r["source"], {}) for r in rows]
        _write_csv(self.out_dir / "summary.csv", columns, rows)
        _write_csv(self.out_dir / "errors.csv", ERROR_COLUMNS, errors)
        self.write_manifest(state)

    def counts(self) -> dict[str, int]:
        values = list(self.status.values())
        return {
            "tasks": len(values),
            "done": sum(v in ("done", "skipped") for v in values),
            "skipped": values.count("skipped"),
            "failed": values.count("failed"),
            "pending": sum(v in ("pending", "running") for v in values),
        }

    def write_manifest(self, state: str) -> None:
        tasks = []
        for t in self.tasks:
            o = self.outcomes.get(t.name)
            entry = {
                "name": t.name,
                "kind": t.kind,
                "source": t.source,
                "model": t.model,
                "file": t.filename,
                "seed": t.seed,
                "fingerprint": t.fingerprint,
                "status": self.status[t.name],
                "reason": self.reason.get(t.name),
                "attempts": self.attempts[t.name],
            }
            if o is not None:
                entry |= {
                    "wall_s": o.wall_s,
                    "worker": o.worker or None,
                    "error": o.error,
                    "traceback": o.traceback,
                    **{
                        k: o.info.get(k)
                        for k in ("fitted_model", "converged", "n_steps", "write_s")
                    },
                }
            tasks.append(entry)
        doc = {
            "format": BATCH_FORMAT,
            "status": state,
            "created_at": self.created,
            "updated_at": _now(),
            "elapsed_s": time.perf_counter() - self.t0,
            "versions": self.versions,
            "settings": self.settings,
            "executor": self.executor,
            "counts": self.counts(),
            "tasks": tasks,
        }
        path = self.out_dir / "batch.json"
        with atomic_path(path) as tmp:
            tmp.write_text(json.dumps(_jsonable(doc), indent=2, allow_nan=False) + "\n")


def _is_pool_crash(exc: BaseException) -> bool:
    from concurrent.futures.process import BrokenProcessPool

    return isinstance(exc, BrokenProcessPool)


def run_batch(
    tasks: Sequence[Task],
    out_dir: str | os.PathLike,
    executor: "Executor",
    *,
    force: bool = False,
    progress: bool = False,
    settings: dict | None = None,
    task_fn: Callable[[Task, str, str], TaskOutcome] = run_task,
) -> BatchResult:
    """Run ``tasks`` on ``executor``, writing runs, ``summary.csv``, ``errors.csv``, ``batch.json``.

    Parameters
    ----------
    tasks : sequence of Task
        From :func:`make_tasks` (distinct names).
    out_dir : path
        An existing folder.
    executor : Executor
        Closed (with its tasks cancelled) if the batch is interrupted; otherwise left open.
    force : bool
        Recompute tasks whose run is already complete.
    progress : bool
        Show a progress bar on stderr.
    settings : dict, optional
        What the manifest records as the batch's settings (the command line's options).
    task_fn : callable
        ``task_fn(task, out_path, token) -> TaskOutcome``, run in the workers (default
        :func:`run_task`; another picklable function for tests).

    Returns
    -------
    BatchResult

    Raises
    ------
    BadInput
        Another batch holds the folder's lock.
    KeyboardInterrupt
        After recording the interruption in ``batch.json``.
    """
    out_dir = Path(out_dir)
    tasks = list(tasks)
    with _folder_lock(out_dir):
        for stale in out_dir.glob(".*.tmp"):  # left by a killed batch; the lock says none runs
            stale.unlink(missing_ok=True)
        token = uuid.uuid4().hex
        with atomic_path(out_dir / _TOKEN_FILE) as tmp:
            tmp.write_text(token)
        state = _State(tasks, out_dir, settings or {}, executor.describe())
        todo = []
        for t in tasks:
            if force:
                state.reason[t.name] = "forced" if (out_dir / t.filename).exists() else "new"
                todo.append(t)
                continue
            outcome, why = _reuse(t, out_dir / t.filename)
            state.reason[t.name] = why
            if outcome is None:
                todo.append(t)
            else:
                state.outcomes[t.name] = outcome
                state.status[t.name] = "skipped"
        state.write("running")
        try:
            _run_todo(state, todo, executor, token, progress, task_fn)
        except BaseException:
            executor.close(cancel=True)
            for name, s in state.status.items():
                if s in ("pending", "running"):
                    state.status[name] = "interrupted"
            state.write("interrupted")
            raise
        state.write("complete")
    counts = state.counts()
    assert counts["pending"] == 0
    return BatchResult(
        out_dir=out_dir,
        n_tasks=len(tasks),
        done=[t.name for t in tasks if state.status[t.name] in ("done", "skipped")],
        skipped=[t.name for t in tasks if state.status[t.name] == "skipped"],
        failed=[t.name for t in tasks if state.status[t.name] == "failed"],
        elapsed_s=time.perf_counter() - state.t0,
        nonfinite=[
            t.name
            for t in tasks
            if t.name in state.outcomes and _has_nonfinite(state.outcomes[t.name].rows)
        ],
        errors={
            t.name: state.outcomes[t.name].error for t in tasks if state.status[t.name] == "failed"
        },
    )


def _run_todo(state, todo, executor, token, progress, task_fn) -> None:
    if not todo:
        return
    from tqdm import tqdm

    by_name = {t.name: t for t in todo}
    bar = tqdm(
        total=len(todo),
        unit="task",
        disable=not progress,
        file=sys.stderr,
        dynamic_ncols=True,
        desc="batch",
    )
    counts = {"done": 0, "failed": 0}

    def postfix():
        running = min(executor.n_workers, len(futures))
        bar.set_postfix_str(
            f"done {counts['done']} failed {counts['failed']} running {running}", refresh=True
        )

    def submit(t: Task):
        state.attempts[t.name] += 1
        state.status[t.name] = "running"
        fut = executor.submit(task_fn, t, str(state.out_dir / t.filename), token)
        futures[fut] = t.name

    futures: dict = {}

    def record(name: str, outcome: TaskOutcome) -> None:
        state.outcomes[name] = outcome
        state.status[name] = "done" if outcome.ok else "failed"
        counts["done" if outcome.ok else "failed"] += 1
        bar.update(1)

    try:
        for t in todo:
            submit(t)
        postfix()
        while futures:
            done, _ = executor.wait(list(futures), timeout=1.0)
            if not done:
                postfix()
                continue
            crashed = []
            for fut in done:
                name = futures.pop(fut)
                outcome = _collect(fut, name, state.out_dir / by_name[name].filename)
                if outcome is None:
                    crashed.append(name)
                else:
                    record(name, outcome)
            if crashed:
                # A dead worker breaks the whole local pool and every future in it: collect
                # them all, start a fresh pool and resubmit (a task at most MAX_ATTEMPTS times).
                deadline = time.monotonic() + 60.0
                while futures and time.monotonic() < deadline:
                    done, _ = executor.wait(list(futures), timeout=1.0)
                    for fut in done:
                        name = futures.pop(fut)
                        outcome = _collect(fut, name, state.out_dir / by_name[name].filename)
                        if outcome is None:
                            crashed.append(name)
                        else:
                            record(name, outcome)
                executor.restart()
                crashed += list(futures.values())  # none left, unless the pool hung
                futures.clear()
                for name in crashed:
                    if state.attempts[name] < MAX_ATTEMPTS:
                        submit(by_name[name])
                    else:
                        record(
                            name,
                            TaskOutcome(
                                name,
                                False,
                                error=f"worker process died {MAX_ATTEMPTS} times running this "
                                "task (a crash, or out of memory)",
                            ),
                        )
            state.write("running")
            postfix()
    finally:
        bar.close()


def _collect(fut, name: str, path: Path) -> TaskOutcome | None:
    """A finished future's outcome (its result file at ``path``); None if the local pool broke."""
    try:
        outcome = fut.result()
    except Exception as e:
        if _is_pool_crash(e):
            return None
        return TaskOutcome(name, False, error=f"worker failed: {_one_line(e)}")
    if not outcome.ok:
        return outcome
    if outcome.payload is not None:
        try:
            with atomic_path(path) as tmp:
                tmp.write_bytes(outcome.payload)
        except OSError as e:
            return TaskOutcome(name, False, error=f"cannot write {path}: {_one_line(e)}")
        outcome.payload = None
    elif not path.is_file():
        return TaskOutcome(name, False, error=f"the worker wrote {path}, but it is not there")
    return outcome
