"""Write the spectral package data of bayesbrdf.physics (DESIGN §3).

Writes, into bayesbrdf/physics/data/:

- ``bands_{9,41,81}.csv``: (N, 3) non-negative channel weights at N wavelengths uniform in
  380-780 nm, from a camera sensitivity set shipped with colour-science times CIE D65;
- ``ior_{Au,Ag,Al,Cu}.csv``: the complex refractive index tables of the shared reference data
  (``$BAYESBRDF_DATA/ior``, Mitsuba's ``data/ior``), with their provenance in the header;

and prints the effective-wavelength presets ``srgb-cmf-centroid`` and ``d65-weighted`` that
``bayesbrdf/physics/spectral.py`` hard-codes.

Weights: w_c(λ_j) = ∫ S_c(λ) D65(λ) φ_j(λ) dλ, where φ_j is the hat function of node j
(linear-interpolation quadrature: exact when ρ(λ) is piecewise linear between the nodes),
integrated by the trapezoidal rule on a 1 nm grid; each channel is normalised to sum 1.
Sensitivities are aligned to 1 nm by colour-science (Sprague interpolation) and clipped at 0.

Usage::

    .venv/bin/python scripts/make_spectral_tables.py [--camera "Nikon 5100 (NPL)"] [--ior DIR]
"""

import argparse
import os
from pathlib import Path

import numpy as np

from bayesbrdf.bench.exact import camera_d65_density

DATA = Path(__file__).resolve().parent.parent / "bayesbrdf" / "physics" / "data"
RANGE_NM = (380.0, 780.0)
BAND_COUNTS = (9, 41, 81)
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
    if args.ior.is_dir():
        write_ior(args.ior)
    else:
        print(f"skipping n,k tables: {args.ior} is not a folder")
    for name, lam in effective_presets().items():
        print(f"effective preset {name}: {np.round(lam / 1000.0, 4).tolist()} µm")


if __name__ == "__main__":
    main()
