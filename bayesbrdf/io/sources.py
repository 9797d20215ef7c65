"""Source strings -> BRDF tables (DESIGN §1.3).

| source | reader |
| --- | --- |
| ``nbrdf:NAME`` | :func:`bayesbrdf.io.nbrdf.read_nbrdf` |
| ``synthetic:PRESET`` | :func:`bayesbrdf.io.synthetic.synthetic_table` |
| anything else | a path, :func:`bayesbrdf.io.merl.read_merl` |
"""

import dataclasses
import os

from bayesbrdf.core.errors import BadInput
from bayesbrdf.core.table import BRDFTable
from bayesbrdf.io.merl import check_convention, read_merl
from bayesbrdf.io.nbrdf import read_nbrdf

__all__ = ["NBRDF_PREFIX", "SYNTHETIC_PREFIX", "open_source"]

NBRDF_PREFIX = "nbrdf:"
SYNTHETIC_PREFIX = "synthetic:"


def _synthetic(preset: str, noise: float | None, seed: int | None, convention: str) -> BRDFTable:
    from bayesbrdf.io.synthetic import synthetic_table

    return synthetic_table(preset, noise=noise, seed=seed, convention=convention)


def open_source(
    spec: str,
    *,
    nbrdf_weights: str | os.PathLike | None = None,
    synthetic_noise: float | None = None,
    synthetic_seed: int | None = None,
    allow_nonfinite: bool = False,
    convention: str = "centre",
) -> BRDFTable:
    """Open a source given as a string.

    Parameters
    ----------
    spec : str
        ``nbrdf:NAME``, ``synthetic:PRESET`` or a path to a MERL ``.binary`` file.
    nbrdf_weights : str or os.PathLike, optional
        Weights file for ``nbrdf:`` sources (default ``nbrdf/merl_nbrdf.npz`` under the data
        home, :func:`bayesbrdf.core.data.get_data_home`).
    synthetic_noise, synthetic_seed : optional
        Override a synthetic preset's noise level and seed.
    allow_nonfinite : bool
        Mask NaN/inf values of MERL files instead of refusing them.
    convention : {"centre", "lower"}
        Bin convention of the grid angles.

    Returns
    -------
    BRDFTable
        With ``provenance["source"] = spec``.

    Raises
    ------
    BadInput
        An empty spec, an empty name after a prefix, or whatever the reader refuses.
    """
    check_convention(convention)
    if not spec:
        raise BadInput("empty source; give a MERL .binary path, nbrdf:NAME or synthetic:PRESET")
    if spec.startswith(NBRDF_PREFIX):
        name = spec[len(NBRDF_PREFIX) :]
        if not name:
            raise BadInput(f"{spec!r}: no material name; write nbrdf:NAME, e.g. nbrdf:brass")
        table = read_nbrdf(name, weights=nbrdf_weights, convention=convention)
    elif spec.startswith(SYNTHETIC_PREFIX):
        preset = spec[len(SYNTHETIC_PREFIX) :]
        if not preset:
            raise BadInput(f"{spec!r}: no preset name; write synthetic:PRESET")
        table = _synthetic(preset, synthetic_noise, synthetic_seed, convention)
    else:
        table = read_merl(spec, convention=convention, allow_nonfinite=allow_nonfinite)
    return dataclasses.replace(table, provenance={**table.provenance, "source": spec})
