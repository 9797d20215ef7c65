"""Printing results: one JSON document with ``--json``, readable text otherwise."""

import json
import math
import sys

import numpy as np

__all__ = ["emit", "to_jsonable"]


def to_jsonable(obj):
    """Convert numpy scalars and arrays to plain Python; NaN and inf become ``None`` (null).

    Undefined numbers are shown as null explicitly rather than as invalid JSON tokens.
    """
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        x = float(obj)
        return x if math.isfinite(x) else None
    return obj


def emit(args, payload: dict, text: str) -> None:
    """Print ``payload`` as JSON when ``args.json`` is set, else print ``text``."""
    if getattr(args, "json", False):
        json.dump(to_jsonable(payload), sys.stdout, indent=2, allow_nan=False)
        sys.stdout.write("\n")
    else:
        sys.stdout.write(text if text.endswith("\n") else text + "\n")
