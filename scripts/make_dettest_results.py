"""Derivative-test results for the README: ``.venv/bin/python scripts/make_dettest_results.py``.

Writes, under ``results/``:

- ``dettest_nbrdf.csv``: for every material of ``$BAYESBRDF_DATA/nbrdf/merl_nbrdf.npz`` (the
  ``nbrdf:NAME`` sources: neural reconstructions of MERL, not the measurements), both
  fractions per channel, the mean prior, the share of the raw "diffraction" cells
  (|N| < 0.01) that lie where Δ < 0.1, the ``auto`` count and the reference fit's α;
- ``dettest_fig1.png``: the 2015 paper's figure 1 for six materials, one row each;
- ``dettest_value_dominance.csv``: on synthetic presets with known lobes, how well the prior
  predicts *value* dominance (φd-mean diffraction lobe > φd-mean specular lobe) beside how
  well it predicts the *shape* class it is built for (|N_model| < |N_S,true| / 2);

and prints a markdown summary. ``BAYESBRDF_DATA`` defaults to ``../shared/data``. Takes a few
minutes (reading the 100 networks dominates).
"""

import argparse
import csv
import os
import sys
import time
from pathlib import Path

import numpy as np

from bayesbrdf.core.atomic import atomic_path
from bayesbrdf.core.table import CHANNELS, BRDFTable
from bayesbrdf.dettest.derivatives import compute_dettest
from bayesbrdf.io.nbrdf import nbrdf_names, nbrdf_weights_path
from bayesbrdf.io.sources import open_source
from bayesbrdf.io.synthetic import PRESETS
from bayesbrdf.physics.geometry import bin_angles, both_above_horizon
from bayesbrdf.physics.lobes import evaluate_components
from bayesbrdf.plots import plot_dettest, save_figure
from bayesbrdf.reduction import reduce_table

ROOT = Path(__file__).resolve().parents[1]
FIG1_MATERIALS = (
    "hematite",
    "ss440",
    "green-plastic",
    "colonial-maple-223",
    "pearl-paint",
    "red-fabric",
)
VALUE_PRESETS = ("metal-diffraction", "plastic", "sharp", "wavelength-free")
NOISE_LEVELS = (0.01, 0.03)


def auc(score: np.ndarray, label: np.ndarray) -> float | None:
    """ROC AUC by Mann-Whitney (ties count ½); None without both classes."""
    pos, neg = np.sort(score[label]), np.sort(score[~label])
    if not pos.size or not neg.size:
        return None
    below = np.searchsorted(neg, pos, side="left")
    equal = np.searchsorted(neg, pos, side="right") - below
    return float((below + 0.5 * equal).sum() / (pos.size * neg.size))


def write_csv(path: Path, rows: list[dict]) -> None:
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def _round(x, nd=4):
    return "" if x is None else round(float(x), nd)


# ---- neural reconstructions of MERL -------------------------------------------------------------


def nbrdf_row(name: str, result) -> dict:
    """One CSV row: fractions per channel, mean prior, where the raw 'diffraction' lies."""
    j = result.to_json()
    row: dict = {"material": name}
    for key in ("diffraction_fraction", "discriminable_fraction", "mean_prior", "n_valid"):
        for ch in CHANNELS:
            v = j["channels"][ch][key]
            row[f"{key}_{ch}"] = v if key == "n_valid" else _round(v)
    row["diffraction_fraction"] = _round(j["diffraction_fraction"])
    row["discriminable_fraction"] = _round(j["discriminable_fraction"])
    row["mean_prior"] = _round(j["mean_prior"])
    below = result.below_threshold
    low_delta = (result.delta < result.min_discriminability)[..., None]
    row["raw_share_low_delta"] = (
        _round((below & low_delta).sum() / below.sum()) if below.any() else ""
    )
    th_deg = np.broadcast_to(np.degrees(result.theta_h)[:, None, None], below.shape)
    row["raw_median_theta_h_deg"] = _round(np.median(th_deg[below]), 2) if below.any() else ""
    row["channel_agreement"] = _round(j["channel_agreement"])
    row["n_diffraction_cells"] = j["n_diffraction_cells"]
    row["auto_includes_diffraction"] = j["auto_includes_diffraction"]
    row["reference_alpha"] = _round(j["reference_fit"]["alpha"], 5)
    return row


def run_nbrdf(weights: Path, out: Path) -> tuple[list[dict], dict, list[float]]:
    names = nbrdf_names(weights)
    rows, fig_results, test_times = [], {}, []
    for i, name in enumerate(names, 1):
        table = open_source(f"nbrdf:{name}", nbrdf_weights=weights)
        reduced = reduce_table(table)
        t0 = time.perf_counter()
        result = compute_dettest(reduced, name=f"nbrdf:{name}")
        test_times.append(time.perf_counter() - t0)
        rows.append(nbrdf_row(name, result))
        if name in FIG1_MATERIALS:
            fig_results[name] = result
        print(f"[{i:3d}/{len(names)}] {name}", file=sys.stderr)
    write_csv(out / "dettest_nbrdf.csv", rows)
    return rows, fig_results, test_times


# ---- value dominance on synthetic presets --------------------------------------------------------


def _table(values: np.ndarray, mask: np.ndarray) -> BRDFTable:
    return BRDFTable(values=np.where(mask, values, 0.0), mask=mask)


def value_rows(preset_name: str, level: float) -> list[dict]:
    """Per channel: AUCs of the prior (and of −|N|) for value dominance and for the shape class."""
    preset = PRESETS[preset_name]
    spec = preset.spec
    th, td, pd = bin_angles()
    th3, td3, pd3 = th[:, None, None], td[None, :, None], pd[None, None, :]
    lobes = evaluate_components(spec, preset.parameters, th3, td3, pd3)
    rho = sum(lobes.values())
    mask = np.broadcast_to(both_above_horizon(th3, td3, pd3)[..., None], rho.shape).copy()
    z = np.random.default_rng(preset.seed).standard_normal(rho.shape)
    result = compute_dettest(reduce_table(_table(rho * np.exp(level * z - 0.5 * level**2), mask)))

    mean_spec = reduce_table(_table(lobes["specular"], mask))
    mean_diff = reduce_table(_table(lobes["diffraction"], mask)).mean
    dominated = mean_diff > mean_spec.mean  # value dominance of the φd means
    n_model = result.stencil(reduce_table(_table(rho, mask)).y)
    n_spec = result.stencil(mean_spec.y)
    shape_class = np.abs(n_model) < np.abs(n_spec) / 2
    informative = result.valid & (np.abs(n_spec) > 4 * result.sigma)
    rows = []
    for c, ch in enumerate(CHANNELS):
        v = result.valid[..., c]
        wide = v & (result.delta > 0.3)
        p, d = result.prior[..., c], dominated[..., c]
        strong = v & (p > 0.9)
        rows.append(
            {
                "preset": preset_name,
                "noise": level,
                "channel": ch,
                "n_valid": int(v.sum()),
                "value_dominated_share": _round(d[v].mean()),
                "auc_prior_value": _round(auc(p[v], d[v]), 3),
                "auc_prior_value_delta_gt_0.3": _round(auc(p[wide], d[wide]), 3),
                "auc_minus_abs_N_value": _round(auc(-np.abs(result.N[..., c][v]), d[v]), 3),
                "n_informative": int(informative[..., c].sum()),
                "n_shape_diffraction": int((informative & shape_class)[..., c].sum()),
                "auc_prior_shape": _round(
                    auc(p[informative[..., c]], shape_class[..., c][informative[..., c]]), 3
                ),
                "share_pi_gt_0.9_value_dominated": _round(d[strong].mean()) if strong.any() else "",
                "share_value_dominated_with_pi_gt_0.9": _round(strong[v & d].mean())
                if (v & d).any()
                else "",
            }
        )
    return rows


# ---- summary ---------------------------------------------------------------------------------


def summary(rows: list[dict], value: list[dict], test_times: list[float]) -> str:
    by_name = {r["material"]: r for r in rows}
    lines = [
        "| material | raw fraction | discriminable fraction | raw cells with Δ < 0.1 "
        "| mean prior | cells π > 0.9, Δ > 0.3 | auto |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name in FIG1_MATERIALS:
        r = by_name[name]
        lines.append(
            f"| {name} | {r['diffraction_fraction']:.3f} | {r['discriminable_fraction']:.3f} "
            f"| {r['raw_share_low_delta']} | {r['mean_prior']:.3f} "
            f"| {r['n_diffraction_cells']} | {r['auto_includes_diffraction']} |"
        )
    n_auto = sum(1 for r in rows if r["auto_includes_diffraction"])
    lines += [
        "",
        f"auto includes diffraction for {n_auto} of {len(rows)} materials; "
        f"median test time after reading {np.median(test_times):.3f} s "
        f"(min {np.min(test_times):.3f}, max {np.max(test_times):.3f}).",
        "",
        "| preset | noise | channel | value-dominated share | AUC π (value) "
        "| AUC −|N| (value) | AUC π (shape) | shape-class cells |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for v in value:
        lines.append(
            f"| {v['preset']} | {v['noise']} | {v['channel']} | {v['value_dominated_share']} "
            f"| {v['auc_prior_value']} | {v['auc_minus_abs_N_value']} | {v['auc_prior_shape']} "
            f"| {v['n_shape_diffraction']} / {v['n_informative']} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "results"), help="output folder")
    args = parser.parse_args(argv)
    os.environ.setdefault("BAYESBRDF_DATA", str(ROOT.parent / "shared" / "data"))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    weights = nbrdf_weights_path()
    rows, fig_results, test_times = run_nbrdf(weights, out)
    fig = plot_dettest(
        [fig_results[n] for n in FIG1_MATERIALS], names=[f"nbrdf:{n}" for n in FIG1_MATERIALS]
    )
    save_figure(fig, out / "dettest_fig1.png", dpi=60)  # under 1 MB (the pre-commit limit)
    value = [row for p in VALUE_PRESETS for s in NOISE_LEVELS for row in value_rows(p, s)]
    write_csv(out / "dettest_value_dominance.csv", value)
    print(summary(rows, value, test_times))
    return 0


if __name__ == "__main__":
    sys.exit(main())
