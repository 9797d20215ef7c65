"""The §4 inclusion rule chosen by ROC: when the derivative test says that a lobe is there.

DESIGN §4 includes a diffraction lobe (``auto``) and lets ``wavelength`` speak (not
``too-few-cells``) when at least ``AUTO_MIN_CELLS`` (θh, θd) cells have a prior π above
``AUTO_MIN_PRIOR`` and a discriminability Δ above ``AUTO_MIN_DELTA``
(:func:`bayesbrdf.dettest.derivatives.n_diffraction_cells`). This benchmark measures how well
that count separates materials with a diffraction lobe from materials without one, and picks the
rule's three numbers from the measurement.

Materials (synthetic, known truth, drawn independently per index): the calibration ranges of
``scripts/calibration.py`` — kd_c ~ U(0.01, 0.3), α ~ logU(0.03, 0.3), ks ~ logU(0.3, 3),
F0_c ~ U(0.05, 0.95), noise σ ~ U(0.01, 0.03) — and, for the *lobe* class, psd_A ~
logU(0.03, 10) 1/sr (weak lobes included, so the curve has a range), psd_b ~ logU(0.7, 4) µm,
psd_c ~ U(1.5, 3.5). The *none* class draws the same specular and noise parameters and has no
lobe, so the classes are matched in α and noise. Each class is generated four ways, the
fitted family being wrong in a known way in the last three:

- ``ggx``: Lambert + GGX (+ lobe), effective wavelengths;
- ``beckmann``: the specular lobe is Beckmann;
- ``two-lobe``: two GGX lobes (α and α·U(2, 5), ks split U(0.3, 0.7) between them);
- ``bands81``: the lobe integrated over 81 wavelengths (``bands:81``).

For every material the derivative test runs on the φd-reduced table and the count is taken
for each candidate (π_min, Δ_min) of :data:`PRIOR_GRID` × :data:`DELTA_GRID`. The operating
point is the candidate and count threshold with the largest true-positive rate whose
false-positive rate is at most :data:`MAX_FPR` in *every* generation way (the worst way
decides, so the rule holds when the model is misspecified too).
"""

import json
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from bayesbrdf.core.atomic import atomic_path
from bayesbrdf.core.errors import BadInput
from bayesbrdf.core.table import BRDFTable
from bayesbrdf.core.versions import git_commit

__all__ = [
    "DELTA_GRID",
    "MAX_FPR",
    "PRIOR_GRID",
    "WAYS",
    "bench_inclusion",
    "count_key",
    "draw_material",
    "operating_point",
    "roc",
    "roc_curves",
    "rule_rates",
]

#: How the materials are generated (module docstring).
WAYS = ("ggx", "beckmann", "two-lobe", "bands81")
#: Candidate π_min and Δ_min of the rule.
PRIOR_GRID = (0.9, 0.99)
DELTA_GRID = (0.2, 0.3, 0.5)
#: The largest false-positive rate allowed in any generation way.
MAX_FPR = 0.05
#: DESIGN §4's rule before this benchmark chose one (kept to show what it did).
PREVIOUS_RULE = {"prior_min": 0.9, "delta_min": 0.3, "min_cells": 200}
_CLASSES = ("lobe", "none")


def draw_material(index: int, cls: str, way: str) -> tuple[BRDFTable, dict[str, Any]]:
    """The synthetic table of material ``index`` of a class and generation way.

    The specular, Lambert and noise parameters depend on ``index`` only, so material ``i`` of
    the two classes differs only by the lobe.

    Returns
    -------
    table : BRDFTable
    truth : dict
        The parameters drawn (``psd_*`` absent for the *none* class).
    """
    from bayesbrdf.io.synthetic import table_from_truth

    if cls not in _CLASSES or way not in WAYS:
        raise BadInput(f"unknown class {cls!r} or way {way!r}; classes {_CLASSES}, ways {WAYS}")
    rng = np.random.default_rng([2027, index])

    def logu(lo: float, hi: float) -> float:
        return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))

    params: dict[str, float] = {f"kd_{c}": float(rng.uniform(0.01, 0.3)) for c in "RGB"}
    params |= {"alpha": logu(0.03, 0.3), "ks": logu(0.3, 3.0)}
    params |= {f"F0_{c}": float(rng.uniform(0.05, 0.95)) for c in "RGB"}
    noise = float(rng.uniform(0.01, 0.03))
    second = {"alpha_ratio": float(rng.uniform(2.0, 5.0)), "split": float(rng.uniform(0.3, 0.7))}
    lobe = {
        "psd_A": logu(0.03, 10.0),
        "psd_b": logu(0.7, 4.0),
        "psd_c": float(rng.uniform(1.5, 3.5)),
    }
    if cls == "lobe":
        params |= lobe
    specular = "beckmann" if way == "beckmann" else "ggx"
    model = f"lambert+{specular}" + ("+diffraction" if cls == "lobe" else "")
    truth = {
        "model": model,
        "spectral": "bands:81" if way == "bands81" else "effective",
        "parameters": params,
        "noise": 0.0 if way == "two-lobe" else noise,
        "seed": 5000 + index,
    }
    if way != "two-lobe":
        return table_from_truth(truth), params | {"noise": noise}
    # Two GGX lobes: the first takes a share `split` of ks, the second (wider) the rest.
    first = table_from_truth(
        truth | {"parameters": params | {"ks": params["ks"] * second["split"]}}
    )
    wide = {k: params[k] for k in ("alpha", "ks", "F0_R", "F0_G", "F0_B")}
    wide |= {"alpha": params["alpha"] * second["alpha_ratio"]}
    wide["ks"] = params["ks"] * (1.0 - second["split"])
    other = table_from_truth({"model": "ggx", "parameters": wide})
    values = first.values + other.values
    z = np.random.default_rng(5000 + index).standard_normal(values.shape)
    values = np.where(first.mask, values * np.exp(noise * z - 0.5 * noise**2), 0.0)
    table = replace(first, values=values)
    return table, params | second | {"noise": noise}


def _counts(table: BRDFTable) -> dict[str, int]:
    """Cells with π > p and Δ > d in some valid channel, for every (p, d) of the grids."""
    from bayesbrdf.dettest.derivatives import compute_dettest
    from bayesbrdf.reduction import reduce_table

    det = compute_dettest(reduce_table(table))
    out = {}
    for p in PRIOR_GRID:
        strong = (det.valid & (det.prior > p)).any(axis=-1)
        for d in DELTA_GRID:
            out[count_key(p, d)] = int((strong & (det.delta > d)).sum())
    return out


def count_key(p: float, d: float) -> str:
    """The CSV column of the count for π > p and Δ > d."""
    return f"n_pi{p:g}_delta{d:g}"


def roc(scores_pos: np.ndarray, scores_neg: np.ndarray) -> tuple[np.ndarray, ...]:
    """ROC of the rule ``score >= t`` over every distinct threshold t.

    Returns
    -------
    thresholds, tpr, fpr : numpy.ndarray
        Thresholds in increasing order (plus one above every score), and the true- and
        false-positive rates at each.

    Examples
    --------
    >>> import numpy as np
    >>> t, tpr, fpr = roc(np.array([5, 9]), np.array([0, 5]))
    >>> t.tolist(), tpr.tolist(), fpr.tolist()
    ([0, 5, 9, 10], [1.0, 1.0, 0.5, 0.0], [1.0, 0.5, 0.0, 0.0])
    """
    pos, neg = np.asarray(scores_pos), np.asarray(scores_neg)
    both = np.concatenate([pos, neg])
    t = np.unique(np.concatenate([both, [both.max() + 1]]))
    tpr = (pos[None, :] >= t[:, None]).mean(axis=1)
    fpr = (neg[None, :] >= t[:, None]).mean(axis=1)
    return t, tpr, fpr


def operating_point(rows: Sequence[dict], max_fpr: float = MAX_FPR) -> dict[str, Any]:
    """The (π_min, Δ_min, count) with the highest TPR whose FPR ≤ ``max_fpr`` in every way.

    Ties go to the lower threshold's candidate in grid order. ``rows`` are the CSV rows of
    :func:`bench_inclusion` (``class``, ``way`` and the count columns).
    """
    best: dict[str, Any] | None = None
    for p in PRIOR_GRID:
        for d in DELTA_GRID:
            key = count_key(p, d)
            pos = np.array([r[key] for r in rows if r["class"] == "lobe"])
            neg = {w: np.array([r[key] for r in rows if r["class"] == "none" and r["way"] == w])
                   for w in WAYS}  # fmt: skip
            t, tpr, _ = roc(pos, np.concatenate(list(neg.values())))
            worst = np.max([(v[None, :] >= t[:, None]).mean(axis=1) for v in neg.values()], 0)
            ok = worst <= max_fpr
            i = int(np.argmax(np.where(ok, tpr, -1.0)))
            cand = {
                "prior_min": p, "delta_min": d, "min_cells": int(t[i]), "tpr": float(tpr[i]),
                "worst_fpr": float(worst[i]),
                "tpr_by_way": {
                    w: float(np.mean([r[key] >= t[i] for r in rows
                                      if r["class"] == "lobe" and r["way"] == w]))
                    for w in WAYS
                },
                "fpr_by_way": {w: float(np.mean(v >= t[i])) for w, v in neg.items()},
            }  # fmt: skip
            if best is None or cand["tpr"] > best["tpr"]:
                best = cand
    assert best is not None
    return best


def roc_curves(rows: Sequence[dict], rule: Mapping[str, Any]) -> dict[str, Any]:
    """The ROC curves of a rule's count, pooled and per way, for :func:`plot_inclusion_roc`.

    Returns
    -------
    dict
        ``{"rule": rule, "ways": {"pooled" or way: (fpr, tpr, i)}}`` with ``i`` the index of
        the rule's own threshold ``min_cells`` on the curve.
    """
    key = count_key(rule["prior_min"], rule["delta_min"])
    ways = {}
    for way in ("pooled", *WAYS):

        def scores(cls: str, way=way) -> np.ndarray:
            return np.array(
                [float(r[key]) for r in rows if r["class"] == cls and way in ("pooled", r["way"])]
            )

        t, tpr, fpr = roc(scores("lobe"), scores("none"))
        i = min(int(np.searchsorted(t, rule["min_cells"])), t.size - 1)
        ways[way] = (fpr, tpr, i)
    return {"rule": dict(rule), "ways": ways}


def rule_rates(rows: Sequence[dict], rule: dict[str, Any]) -> dict[str, Any]:
    """The rule with its true- and false-positive rates per generation way on ``rows``."""
    key = count_key(rule["prior_min"], rule["delta_min"])
    rate = {
        cls: {
            w: float(np.mean([r[key] >= rule["min_cells"] for r in rows
                              if r["class"] == cls and r["way"] == w]))
            for w in WAYS
        }
        for cls in _CLASSES
    }  # fmt: skip
    return dict(rule) | {"tpr_by_way": rate["lobe"], "fpr_by_way": rate["none"]}


def _code_rule() -> dict[str, Any]:
    from bayesbrdf.dettest.derivatives import AUTO_MIN_CELLS, AUTO_MIN_DELTA, AUTO_MIN_PRIOR

    return {"prior_min": AUTO_MIN_PRIOR, "delta_min": AUTO_MIN_DELTA, "min_cells": AUTO_MIN_CELLS}


def bench_inclusion(
    *,
    n: int = 40,
    out: str | os.PathLike | None = None,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run the benchmark: ``n`` materials per class and way (module docstring).

    Resumable: with ``out``, materials already in ``inclusion_roc.csv`` are not generated
    again; the CSV is rewritten atomically after each material, then ``inclusion_roc.json``
    and the figure ``inclusion_roc.png`` (:func:`bayesbrdf.plots.plot_inclusion_roc` of
    :func:`roc_curves`).

    Returns
    -------
    dict
        ``n``, ``operating_point`` (:func:`operating_point`), ``rule_in_code`` (the rule of the
        code at ``commit``) and ``rule_before`` (:data:`PREVIOUS_RULE`) measured on the same
        materials (:func:`rule_rates`), ``commit``, ``wall_s``.
    """
    import csv

    if int(n) != n or n < 2:
        raise BadInput(f"n must be an integer >= 2 (materials per class and way), got {n!r}")
    folder = Path(out) if out is not None else None
    if folder is not None and not folder.is_dir():
        raise BadInput(f"--out {folder}: not an existing folder; create it first")
    path = folder / "inclusion_roc.csv" if folder is not None else None
    rows: list[dict] = []
    if path is not None and path.exists():
        with open(path, newline="") as f:
            rows = [
                {
                    k: (v if k in ("class", "way", "commit") or v == "" else float(v))
                    for k, v in r.items()
                }  # fmt: skip
                for r in csv.DictReader(f)
            ]
    done = {(int(r["index"]), r["class"], r["way"]) for r in rows}
    t0 = time.perf_counter()
    commit = git_commit(short=True)
    for i in range(int(n)):
        for way in WAYS:
            for cls in _CLASSES:
                if (i, cls, way) in done:
                    continue
                table, truth = draw_material(i, cls, way)
                row = {"index": i, "class": cls, "way": way, **_counts(table)}
                row |= {k: truth[k] for k in ("alpha", "noise", "psd_A") if k in truth}
                row["commit"] = commit
                rows.append(row)
                if log is not None:
                    log(f"{i} {cls} {way}: {row[count_key(0.9, 0.3)]} cells")
                if path is not None:
                    _write(path, rows)
    rows = [r for r in rows if int(r["index"]) < n]
    result: dict[str, Any] = {
        "n": int(n),
        "max_fpr": MAX_FPR,
        "operating_point": operating_point(rows),
        "rule_in_code": rule_rates(rows, _code_rule()),
        "rule_before": rule_rates(rows, PREVIOUS_RULE),
        "commit": commit,
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    if folder is not None:
        from bayesbrdf.plots import plot_inclusion_roc, save_figure

        with atomic_path(folder / "inclusion_roc.json") as tmp:
            Path(tmp).write_text(json.dumps(result, indent=2) + "\n")
        curves = {
            "chosen by ROC": roc_curves(rows, result["operating_point"]),
            "before": roc_curves(rows, result["rule_before"]),
        }
        fig = plot_inclusion_roc(curves, max_fpr=MAX_FPR)
        save_figure(fig, folder / "inclusion_roc.png", dpi=80)
    return result


def _write(path: Path, rows: list[dict]) -> None:
    import csv

    keys = ["index", "class", "way", *(count_key(p, d) for p in PRIOR_GRID for d in DELTA_GRID)]
    keys += ["alpha", "noise", "psd_A", "commit"]
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys, restval="")
        w.writeheader()
        for r in sorted(rows, key=lambda r: (int(r["index"]), r["way"], r["class"])):
            w.writerow({k: (int(v) if k.startswith("n_") or k == "index" else v)
                        for k, v in r.items()})  # fmt: skip
