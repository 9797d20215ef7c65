"""The BRDF table every source returns (DESIGN §1.3)."""

from dataclasses import dataclass, field

import numpy as np

__all__ = ["CHANNELS", "MERL_SCALE", "N_THETA_H", "N_THETA_D", "N_PHI_D", "BRDFTable"]

CHANNELS = ("R", "G", "B")
#: MERL raw value -> BRDF in 1/sr, per channel (R, G, B).
MERL_SCALE = np.array([1.0 / 1500.0, 1.15 / 1500.0, 1.66 / 1500.0])
N_THETA_H, N_THETA_D, N_PHI_D = 90, 90, 180


@dataclass(frozen=True, eq=False)
class BRDFTable:
    """A BRDF on the MERL half-angle grid.

    Attributes
    ----------
    values : numpy.ndarray
        (90, 90, 180, 3) float64, BRDF in 1/sr indexed ``[i_theta_h, i_theta_d, i_phi_d, c]``.
        Entries where ``mask`` is False are 0 and carry no information.
    mask : numpy.ndarray
        (90, 90, 180, 3) bool, True where the value is valid (measured, above the horizon).
    convention : str
        Bin convention of the angles the values stand for: ``"centre"`` (default) or ``"lower"``.
    provenance : dict
        Where the table came from: ``{"kind": "merl", "path": ..., "sha256": ...}``,
        ``{"kind": "nbrdf", "name": ...}`` or ``{"kind": "synthetic", "preset": ..., ...}``.
    raw : numpy.ndarray or None
        The planar (3, 90, 90, 180) float64 array as stored in a MERL file, when the table was
        read from one; the writer uses it so that read -> write is byte for byte.
    """

    values: np.ndarray
    mask: np.ndarray
    convention: str = "centre"
    provenance: dict = field(default_factory=dict)
    raw: np.ndarray | None = None

    @property
    def name(self) -> str:
        """A short human name for the source."""
        p = self.provenance
        return str(p.get("source") or p.get("path") or p.get("name") or p.get("preset") or "?")

    def valid_fraction(self) -> np.ndarray:
        """Share of valid entries per channel, shape (3,)."""
        return self.mask.reshape(-1, 3).mean(axis=0)
