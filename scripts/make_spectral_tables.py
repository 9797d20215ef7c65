"""Write the spectral package data of bayesbrdf.physics (DESIGN §3).

Writes, into bayesbrdf/physics/data/:

- ``bands_{9,41,81}.csv``: (N, 3) non-negative channel weights at N wavelengths uniform in
  380-780 nm, from a camera sensitivity set shipped with colour-science times CIE D65;
- ``quadrature.csv``: for N = 1..6 and each channel, the N-point Gauss rule (in λ) of that
  channel's weight on the 1 nm grid (the ``quadrature:N`` spectral mode);
- ``ior_{Au,Ag,Al,Cu}.csv``: the complex refractive index tables of the shared reference data
  (``$BAYESBRDF_DATA/ior``, Mitsuba's ``data/ior``), with their provenance in the header;

and prints the effective-wavelength presets ``srgb-cmf-centroid`` and ``d65-weighted`` that
``bayesbrdf/physics/spectral.py`` hard-codes.

Weights: w_c(λ_j) = ∫ S_c(λ) D65(λ) φ_j(λ) dλ, where φ_j is the hat function of node j
(linear-interpolation quadrature: exact when ρ(λ) is piecewise linear between the nodes),
integrated by the trapezoidal rule on a 1 nm grid; each channel is normalised to sum 1.
Sensitivities are aligned to 1 nm by colour-science (Sprague interpolation) and clipped at 0.

Gauss rules: channel c's measure is the 1 nm reference of the accuracy benchmark,
w_c(λ_j) ∝ S_c(λ_j) D65(λ_j) Δ_j with trapezoidal Δ_j
(:func:`bayesbrdf.bench.exact.fine_band_weights`). Its orthonormal polynomials in λ come from
the Stieltjes procedure on those 401 points (with full re-orthogonalisation), and the nodes and
weights from the eigen-decomposition of their Jacobi matrix (Golub & Welsch 1969). The N-point
rule integrates every polynomial of degree <= 2N - 1 in λ exactly against w_c. The variable λ
was chosen by measurement: for the 2015 lobe (1 + b² x²/λ²)^(−(c+1)/2) over b in 0.1-20 µm,
c in 1.05-6, x in 0-2, rules in λ converge faster than rules in 1/λ or 1/λ² (max |Δ log S|
1.7e-5 against 1.5e-3 and 4.0e-3 at N = 3), since far in the tail the lobe is ∝ λ^(c+1).

Usage::

    .venv/bin/python scripts/make_spectral_tables.py [--camera "Nikon 5100 (NPL)"] [--ior DIR]
"""

import argparse
import os
from pathlib import Path

import numpy as np

from bayesbrdf.bench.exact import camera_d65_density, fine_band_weights

DATA = Path(__file__).resolve().parent.parent / "bayesbrdf" / "physics" / "data"
RANGE_NM = (380.0, 780.0)
BAND_COUNTS = (9, 41, 81)
QUADRATURE_COUNTS = (1, 2, 3, 4, 5, 6)
METALS = {"Au": "gold", "Ag": "silver", "Al": "aluminium", "Cu": "copper"}
DEFAULT_CAMERA = "Nikon 5100 (NPL)"


def hat_weights(nodes: np.ndarray, grid: np.ndarray, density: np.ndarray) -> np.ndarray:
    """(3, n) ∫ density_c(λ) φ_j(λ) dλ with hat functions φ_j on ``nodes``, trapezoidal rule."""
    out = np.empty((density.shape[1], nodes.size))
    for j in range(nodes.size):
        hat = np.interp(grid, nodes, np.eye(nodes.size)[j])
        out[:, j] = np.trapezoid(density * hat[:, None], grid, axis=0)
    return out / out.sum(axis=1, keepdims=True)


def band_table(n: int, camera: str = DEFAULT_CAMERA) -> tuple[np.ndarray, np.ndarray]:
    """Nodes (nm) and (3, n) normalised weights of ``bands:n``."""
    nodes = np.linspace(RANGE_NM[0], RANGE_NM[1], n)
    grid, density = camera_d65_density(camera)
    return nodes, hat_weights(nodes, grid, density)


def gauss_rule(u: np.ndarray, weights: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The n-point Gauss rule of the discrete measure Σ_j weights_j δ(u − u_j).

    Stieltjes procedure for the three-term recurrence of the measure's orthonormal
    polynomials (u mapped to [-1, 1], each new polynomial re-orthogonalised against the earlier
    ones), then the Golub-Welsch eigenproblem of the n × n Jacobi matrix.

    Parameters
    ----------
    u : numpy.ndarray
        (m,) support points, m >= n distinct values.
    weights : numpy.ndarray
        (m,) >= 0 masses, at least n of them positive.
    n : int
        Number of nodes.

    Returns
    -------
    nodes : numpy.ndarray
        (n,) increasing, inside [min u, max u].
    masses : numpy.ndarray
        (n,) > 0, summing to ``weights.sum()``.

    References
    ----------
    G. H. Golub and J. H. Welsch, "Calculation of Gauss quadrature rules", Math. Comp. 23
    (1969) 221-230. W. Gautschi, *Orthogonal Polynomials: Computation and Approximation*,
    Oxford (2004), §2.2.3.
    """
    lo, hi = float(u.min()), float(u.max())
    t = (2.0 * u - lo - hi) / (hi - lo)
    total = float(weights.sum())
    alpha, beta = np.zeros(n), np.zeros(max(n - 1, 0))
    basis = [np.full(u.size, 1.0 / np.sqrt(total))]
    for k in range(n):
        p = basis[k]
        alpha[k] = np.sum(weights * t * p * p)
        if k == n - 1:
            break
        r = t * p
        for _ in range(2):  # Gram-Schmidt twice against every earlier polynomial
            for q in basis:
                r = r - np.sum(weights * r * q) * q
        beta[k] = np.sqrt(np.sum(weights * r * r))
        basis.append(r / beta[k])
    jacobi = np.diag(alpha) + np.diag(beta, 1) + np.diag(beta, -1)
    eig, vec = np.linalg.eigh(jacobi)
    return lo + (eig + 1.0) * 0.5 * (hi - lo), total * vec[0] ** 2


def quadrature_table() -> np.ndarray:
    """Rows ``(n, channel, wavelength_nm, weight)`` of every ``quadrature:n`` rule."""
    lam_um, w = fine_band_weights()
    rows = []
    for n in QUADRATURE_COUNTS:
        for c in range(3):
            nodes, masses = gauss_rule(np.asarray(lam_um) * 1000.0, np.asarray(w[c]), n)
            rows += [(n, c, x, m / masses.sum()) for x, m in zip(nodes, masses, strict=True)]
    return np.array(rows)


def write_quadrature() -> None:
    import colour

    table = quadrature_table()
    header = (
        "bayesbrdf spectral quadrature, quadrature:N (DESIGN §3). Written by "
        f"scripts/make_spectral_tables.py with colour-science {colour.__version__}.\n"
        "For each N and channel (0 R, 1 G, 2 B): the N-point Gauss rule in wavelength of the "
        "channel's weight w_c on the 1 nm grid\n"
        f"{RANGE_NM[0]:g}-{RANGE_NM[1]:g} nm, w_c(lambda_j) = S_c * D65 * trapezoid weight "
        f"(bayesbrdf.bench.exact.fine_band_weights), S_c = {DEFAULT_CAMERA!r},\n"
        "(Stieltjes procedure + Golub-Welsch). Exact for polynomials of degree <= 2N-1 in "
        "lambda; weights per (N, channel) sum to 1.\n"
        "n,channel,wavelength_nm,weight"
    )
    np.savetxt(
        DATA / "quadrature.csv",
        table,
        delimiter=",",
        fmt=("%d", "%d", "%.17g", "%.17g"),
        header=header,
    )
    for n in QUADRATURE_COUNTS:
        rule = table[table[:, 0] == n]
        nodes = [np.round(rule[rule[:, 1] == c, 2], 1).tolist() for c in range(3)]
        print(f"quadrature:{n}: nodes (nm) R {nodes[0]}, G {nodes[1]}, B {nodes[2]}")


def effective_presets() -> dict[str, np.ndarray]:
    """The ``srgb-cmf-centroid`` and ``d65-weighted`` presets, nm."""
    import colour

    shape = colour.SpectralShape(RANGE_NM[0], RANGE_NM[1], 1.0)
    grid = np.arange(RANGE_NM[0], RANGE_NM[1] + 0.5, 1.0)
    cmf = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"].copy().align(shape).values
    rgb = cmf @ np.asarray(colour.RGB_COLOURSPACES["sRGB"].matrix_XYZ_to_RGB).T
    d65 = colour.SDS_ILLUMINANTS["D65"].copy().align(shape).values[:, None]

    def centroid(w):
        return (grid[:, None] * w).sum(axis=0) / w.sum(axis=0)

    return {
        "srgb-cmf-centroid": centroid(np.abs(rgb)),
        "d65-weighted": centroid(np.clip(rgb * d65, 0.0, None)),
    }


def write_bands(camera: str) -> None:
    import colour

    for n in BAND_COUNTS:
        nodes, w = band_table(n, camera)
        header = (
            f"bayesbrdf spectral band weights, bands:{n} (DESIGN §3). Written by "
            f"scripts/make_spectral_tables.py with colour-science {colour.__version__}.\n"
            f"Channel weights w_c(lambda_j) = integral of S_c * D65 * hat_j over {RANGE_NM[0]:g}-"
            f"{RANGE_NM[1]:g} nm (1 nm trapezoid),\n"
            f"S_c = colour.MSDS_CAMERA_SENSITIVITIES[{camera!r}] (Sprague-aligned, clipped at 0),"
            " D65 = colour.SDS_ILLUMINANTS['D65'];\n"
            "hat_j = linear-interpolation basis of node j. Each channel sums to 1. "
            "MERL's own camera sensitivities are not published.\n"
            "wavelength_nm,R,G,B"
        )
        table = np.column_stack([nodes, w.T])
        np.savetxt(DATA / f"bands_{n}.csv", table, delimiter=",", fmt="%.10g", header=header)
        print(f"bands_{n}.csv: centroids (nm) {np.round((w * nodes).sum(1), 2)}")


def write_ior(ior_dir: Path) -> None:
    for metal, name in METALS.items():
        eta = np.loadtxt(ior_dir / f"{metal}.eta.spd")
        k = np.loadtxt(ior_dir / f"{metal}.k.spd")
        if not np.array_equal(eta[:, 0], k[:, 0]):
            raise SystemExit(f"{metal}: n and k tables have different wavelengths")
        header = (
            f"Complex refractive index n + ik of {name} ({metal}). Wavelength in nm.\n"
            f"Source: the Mitsuba renderer's data/ior/{metal}.eta.spd and {metal}.k.spd\n"
            "(github.com/mitsuba-renderer/mitsuba), as copied into bayesbrdf's shared reference "
            "data;\nvalues unchanged. The original files' header says Angstrom, but the "
            "wavelengths are in nanometres.\nWritten by scripts/make_spectral_tables.py.\n"
            "wavelength_nm,n,k"
        )
        table = np.column_stack([eta[:, 0], eta[:, 1], k[:, 1]])
        np.savetxt(DATA / f"ior_{metal}.csv", table, delimiter=",", fmt="%.6f", header=header)
        print(f"ior_{metal}.csv: {len(table)} rows, {table[0, 0]:.1f}-{table[-1, 0]:.1f} nm")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--camera", default=DEFAULT_CAMERA, help="colour camera sensitivity set")
    parser.add_argument(
        "--ior",
        type=Path,
        default=Path(os.environ.get("BAYESBRDF_DATA", "../shared/data")) / "ior",
        help="folder of the Mitsuba .spd tables (default: $BAYESBRDF_DATA/ior)",
    )
    args = parser.parse_args()
    DATA.mkdir(parents=True, exist_ok=True)
    write_bands(args.camera)
    if args.camera == DEFAULT_CAMERA:
        write_quadrature()
    else:
        print("skipping quadrature.csv: its measure is the 1 nm reference of the default camera")
    if args.ior.is_dir():
        write_ior(args.ior)
    else:
        print(f"skipping n,k tables: {args.ior} is not a folder")
    for name, lam in effective_presets().items():
        print(f"effective preset {name}: {np.round(lam / 1000.0, 4).tolist()} µm")


if __name__ == "__main__":
    main()
