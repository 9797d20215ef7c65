"""``bayesbrdf info SOURCE``: shape, valid fraction and value range per channel (DESIGN §8)."""

import argparse

import numpy as np

from bayesbrdf.cli.args import add_source_argument, open_source_from_args
from bayesbrdf.cli.output import emit
from bayesbrdf.core.table import CHANNELS, BRDFTable
from bayesbrdf.reduction import reduce_table

__all__ = ["HELP", "add_arguments", "info_payload", "main"]

HELP = "shape, valid fraction, value range and mirror-bin noise per channel of a BRDF source"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``SOURCE`` argument."""
    add_source_argument(parser)


def info_payload(spec: str, table: BRDFTable) -> dict:
    """The JSON document of ``info``.

    Parameters
    ----------
    spec : str
        The source as the user wrote it.
    table : BRDFTable
        The opened source.

    Returns
    -------
    dict
        ``source``, ``provenance``, ``convention``, ``shape``, ``channels``, and per channel
        (dicts keyed R, G, B) ``valid_fraction``, ``n_valid``, ``min``, ``max`` (over valid
        values; None for an empty channel) and ``noise_level`` (pooled mirror-bin noise of
        ``log(ρ + ε)`` over the reduction's valid cells; None when no mirror pair exists);
        ``empty_channels`` lists the channels with no valid sample.
    """
    reduced = reduce_table(table)
    n_valid = np.count_nonzero(table.mask.reshape(-1, len(CHANNELS)), axis=0)
    fraction = table.valid_fraction()
    n_pairs = reduced.n_pairs
    assert n_pairs is not None  # reduce_table always counts the mirror pairs
    pooled_pairs = np.where(reduced.valid, n_pairs, 0).sum(axis=(0, 1))
    per: dict[str, dict[str, float | int | None]] = {
        key: {} for key in ("valid_fraction", "n_valid", "min", "max", "noise_level")
    }
    empty = []
    for c, ch in enumerate(CHANNELS):
        valid_values = table.values[..., c][table.mask[..., c]]
        per["valid_fraction"][ch] = float(fraction[c])
        per["n_valid"][ch] = int(n_valid[c])
        if valid_values.size:
            per["min"][ch] = float(valid_values.min())
            per["max"][ch] = float(valid_values.max())
        else:
            per["min"][ch] = per["max"][ch] = None
            empty.append(ch)
        per["noise_level"][ch] = float(reduced.noise_level[c]) if pooled_pairs[c] else None
    return {
        "source": spec,
        "provenance": dict(table.provenance),
        "convention": table.convention,
        "shape": list(table.values.shape),
        "channels": list(CHANNELS),
        **per,
        "empty_channels": empty,
    }


def _fmt(x: float | None, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def info_text(payload: dict) -> str:
    """The readable form of :func:`info_payload`."""
    prov = payload["provenance"]
    details = ", ".join(f"{k} {v}" for k, v in prov.items() if k not in ("kind", "source"))
    lines = [
        f"source      {payload['source']}",
        f"kind        {prov.get('kind', '?')}" + (f" ({details})" if details else ""),
        "shape       "
        + " x ".join(str(n) for n in payload["shape"])
        + f" (theta_h, theta_d, phi_d, channel), {payload['convention']} bin angles",
        "",
        f"{'channel':<8} {'valid':>8} {'n_valid':>9} {'min 1/sr':>10} {'max 1/sr':>10} "
        f"{'noise':>7}",
    ]
    for ch in payload["channels"]:
        lines.append(
            f"{ch:<8} {100 * payload['valid_fraction'][ch]:7.2f}% {payload['n_valid'][ch]:>9} "
            f"{_fmt(payload['min'][ch], '10.3g'):>10} {_fmt(payload['max'][ch], '10.4g'):>10} "
            f"{_fmt(payload['noise_level'][ch], '7.3f'):>7}"
        )
    lines.append("noise: pooled mirror-bin (k, 179-k) noise of log(rho + eps) per bin")
    if payload["empty_channels"]:
        lines.append(
            f"empty channels: {', '.join(payload['empty_channels'])} (no valid sample; "
            "commands that fit or test them will refuse)"
        )
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    """Open the source and print its summary."""
    table = open_source_from_args(args.source, args)
    payload = info_payload(args.source, table)
    emit(args, payload, info_text(payload))
    return 0
