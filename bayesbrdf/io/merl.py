"""MERL ``.binary`` reader and writer (DESIGN §1.1).

A MERL file is a header of three little-endian int32 ``(90, 90, 180)`` followed by
3 × 1,458,000 little-endian float64, exactly 34,992,012 bytes. Channels are planar (all R, then
all G, then all B); within a channel the flat index is ``i_phi_d + 180 i_theta_d +
16200 i_theta_h``. Raw values times ``MERL_SCALE`` are the BRDF in 1/sr; negative raw values
mean "not measured".

The reader keeps the planar raw array in ``BRDFTable.raw`` so that read -> write is byte for
byte (scaling by 1/1500 and back is not exact in floating point).
"""

import functools
import hashlib
import os
from pathlib import Path

import numpy as np

from bayesbrdf.core.atomic import atomic_path
from bayesbrdf.core.errors import BadInput
from bayesbrdf.core.table import CHANNELS, MERL_SCALE, N_PHI_D, N_THETA_D, N_THETA_H, BRDFTable
from bayesbrdf.physics.geometry import CONVENTIONS, bin_angles, both_above_horizon

__all__ = [
    "MERL_DIMS",
    "MERL_FILE_SIZE",
    "MERL_HEADER_SIZE",
    "check_convention",
    "horizon_mask",
    "planar_raw",
    "read_merl",
    "write_merl",
]

MERL_DIMS = (N_THETA_H, N_THETA_D, N_PHI_D)
MERL_HEADER_SIZE = 12
_N_PER_CHANNEL = N_THETA_H * N_THETA_D * N_PHI_D
MERL_FILE_SIZE = MERL_HEADER_SIZE + 8 * len(CHANNELS) * _N_PER_CHANNEL  # 34,992,012
_PLANAR_SHAPE = (len(CHANNELS), *MERL_DIMS)
_TABLE_SHAPE = (*MERL_DIMS, len(CHANNELS))


@functools.cache
def _horizon_mask(convention: str) -> np.ndarray:
    theta_h, theta_d, phi_d = bin_angles(convention)
    ok = both_above_horizon(theta_h[:, None, None], theta_d[None, :, None], phi_d[None, None, :])
    ok.setflags(write=False)
    return ok


def horizon_mask(convention: str = "centre") -> np.ndarray:
    """Bins whose two directions are both above the horizon at the bin angles.

    Parameters
    ----------
    convention : {"centre", "lower"}
        Bin convention of the angles (DESIGN §1.1).

    Returns
    -------
    numpy.ndarray
        (90, 90, 180) bool, read-only, indexed ``[i_theta_h, i_theta_d, i_phi_d]``.
    """
    check_convention(convention)
    return _horizon_mask(convention)


def check_convention(convention: str) -> None:
    """Raise BadInput unless ``convention`` is a known bin convention."""
    if convention not in CONVENTIONS:
        raise BadInput(
            f"unknown bin convention {convention!r}; use one of {', '.join(CONVENTIONS)}"
        )


def _check_readable(path: Path) -> None:
    if not path.exists():
        raise BadInput(f"{path}: no such file; give the path of a MERL .binary file")
    if path.is_dir():
        raise BadInput(f"{path}: is a directory, not a MERL .binary file; give a file path")
    if not path.is_file():
        raise BadInput(f"{path}: not a regular file; give the path of a MERL .binary file")


def _check_header(path: Path, data: bytes) -> None:
    size = len(data)
    if size == 0:
        raise BadInput(f"{path}: empty file (0 bytes); a MERL .binary file has {MERL_FILE_SIZE}")
    if size < MERL_HEADER_SIZE:
        raise BadInput(
            f"{path}: truncated file: {size} bytes, shorter than the 12-byte header; "
            f"a MERL .binary file has {MERL_FILE_SIZE} bytes"
        )
    dims = tuple(int(d) for d in np.frombuffer(data, dtype="<i4", count=3))
    if dims != MERL_DIMS:
        swapped = tuple(int(d) for d in np.frombuffer(data, dtype=">i4", count=3))
        if swapped == MERL_DIMS:
            raise BadInput(
                f"{path}: big-endian header (dims read little-endian as {dims}, byte-swapped "
                f"{MERL_DIMS}); MERL files are little-endian: convert the file "
                "(header int32 and float64 values) to little-endian"
            )
        raise BadInput(
            f"{path}: wrong header dims {dims}, expected {MERL_DIMS} "
            "(n_theta_h, n_theta_d, n_phi_d); not a MERL .binary file"
        )
    if size < MERL_FILE_SIZE:
        raise BadInput(
            f"{path}: truncated file: {size} bytes, expected {MERL_FILE_SIZE} "
            f"({MERL_FILE_SIZE - size} bytes missing); re-copy or re-download it"
        )
    if size > MERL_FILE_SIZE:
        raise BadInput(
            f"{path}: {size - MERL_FILE_SIZE} trailing bytes after the data "
            f"({size} bytes, expected {MERL_FILE_SIZE}); not a MERL .binary file"
        )


def _first_location(bad: np.ndarray) -> tuple[int, int, int, str]:
    """(i_theta_h, i_theta_d, i_phi_d, channel) of the first True of a planar array."""
    flat = int(np.flatnonzero(bad.ravel())[0])
    c, ih, jd, kp = np.unravel_index(flat, _PLANAR_SHAPE)
    return int(ih), int(jd), int(kp), CHANNELS[int(c)]


def read_merl(
    path: str | os.PathLike,
    *,
    convention: str = "centre",
    allow_nonfinite: bool = False,
) -> BRDFTable:
    """Read a MERL ``.binary`` file.

    Parameters
    ----------
    path : str or os.PathLike
        The file.
    convention : {"centre", "lower"}
        Bin convention of the angles the values stand for (DESIGN §1.1).
    allow_nonfinite : bool
        Mask NaN and ±inf values instead of refusing the file.

    Returns
    -------
    BRDFTable
        ``values`` in 1/sr (0 where masked); ``mask`` True where the raw value is finite,
        non-negative and both directions are above the horizon at the bin angles; ``raw`` the
        planar (3, 90, 90, 180) array as stored (read-only). ``provenance`` holds ``kind``,
        ``path`` (absolute), ``sha256``, and the counts ``n_missing`` (negative raw values),
        ``n_nonfinite`` and ``n_horizon_masked`` (non-negative values at bins whose bin angle is
        below the horizon).

    Raises
    ------
    BadInput
        Missing path, a directory, wrong size or header, a big-endian header, or non-finite
        values (unless ``allow_nonfinite``). The message names the file.
    """
    check_convention(convention)
    path = Path(path)
    _check_readable(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise BadInput(f"{path}: cannot read: {e.strerror or e}") from e
    _check_header(path, data)

    raw = np.frombuffer(data, dtype="<f8", offset=MERL_HEADER_SIZE).reshape(_PLANAR_SHAPE)
    finite = np.isfinite(raw)
    n_nonfinite = int(finite.size - np.count_nonzero(finite))
    if n_nonfinite and not allow_nonfinite:
        ih, jd, kp, ch = _first_location(~finite)
        raise BadInput(
            f"{path}: {n_nonfinite} non-finite values (NaN/inf), the first at "
            f"(i_theta_h, i_theta_d, i_phi_d, channel) = ({ih}, {jd}, {kp}, {ch}); "
            "the file is corrupt; pass --allow-nonfinite to mask them"
        )
    with np.errstate(invalid="ignore"):  # NaN compares False; +inf is caught by ``finite``
        measured = finite & (raw >= 0.0)
    n_missing = int(np.count_nonzero(finite & ~measured))
    above = horizon_mask(convention)
    mask_planar = measured & above[None]
    n_horizon = int(np.count_nonzero(measured & ~above[None]))

    mask = np.moveaxis(mask_planar, 0, -1).copy()
    scaled = np.moveaxis(raw, 0, -1) * MERL_SCALE
    values = np.where(mask, scaled, 0.0)

    provenance = {
        "kind": "merl",
        "path": str(path.resolve()),
        "sha256": hashlib.sha256(data).hexdigest(),
        "n_missing": n_missing,
        "n_nonfinite": n_nonfinite,
        "n_horizon_masked": n_horizon,
    }
    return BRDFTable(
        values=values, mask=mask, convention=convention, provenance=provenance, raw=raw
    )


def _raw_matches(table: BRDFTable) -> bool:
    """True when ``table.raw`` is the planar array ``values`` and ``mask`` came from."""
    raw = table.raw
    if raw is None or raw.shape != _PLANAR_SHAPE:
        return False
    with np.errstate(invalid="ignore", over="ignore"):
        expected = np.where(table.mask, np.moveaxis(raw, 0, -1) * MERL_SCALE, 0.0)
    return bool(np.array_equal(expected, table.values))


def planar_raw(table: BRDFTable) -> np.ndarray:
    """The planar (3, 90, 90, 180) raw array a MERL file of ``table`` holds.

    ``table.raw`` when it agrees with ``values`` and ``mask`` (a table read from a file);
    otherwise ``values / MERL_SCALE`` with masked entries -1.0.
    """
    if _raw_matches(table):
        return np.ascontiguousarray(table.raw, dtype="<f8")
    raw = np.where(table.mask, table.values / MERL_SCALE, -1.0)
    return np.ascontiguousarray(np.moveaxis(raw, -1, 0), dtype="<f8")


def write_merl(path: str | os.PathLike, table: BRDFTable) -> None:
    """Write a table as a MERL ``.binary`` file, atomically.

    Parameters
    ----------
    path : str or os.PathLike
        Destination; its directory must exist. An existing file is replaced.
    table : BRDFTable
        The table. When ``table.raw`` is present and agrees with ``values`` and ``mask`` it
        is written as is (read -> write is byte for byte); otherwise ``values / MERL_SCALE``
        is written with masked entries as -1.0.

    Raises
    ------
    BadInput
        If the table has the wrong shape, or valid values that are negative or non-finite,
        or the destination directory does not exist. Nothing is written then.
    """
    path = Path(path)
    if table.values.shape != _TABLE_SHAPE or table.mask.shape != _TABLE_SHAPE:
        raise BadInput(
            f"cannot write {path}: table shape {table.values.shape}, expected {_TABLE_SHAPE}"
        )
    valid = table.values[table.mask]
    with np.errstate(invalid="ignore"):
        n_bad = int(np.count_nonzero(~(np.isfinite(valid) & (valid >= 0.0))))
    if n_bad:
        raise BadInput(
            f"cannot write {path}: {n_bad} valid values are negative or non-finite; "
            "mask them or fix the table"
        )
    if not path.parent.is_dir():
        raise BadInput(f"cannot write {path}: directory {path.parent} does not exist")
    if path.is_dir():
        raise BadInput(f"cannot write {path}: is a directory; give a file path")
    raw = planar_raw(table)
    header = np.asarray(MERL_DIMS, dtype="<i4").tobytes()
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(header)
        f.write(memoryview(raw).cast("B"))
