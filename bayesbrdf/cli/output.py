"""Printing results: one JSON document with ``--json``, readable text otherwise.

Also what goes to stderr besides errors: a line per stage of work (:func:`stage_printer`,
silenced by ``--quiet``), the sampler's bar only on a terminal (:func:`show_bar`), and the
translation of library messages, which name options as keywords (``max_steps=100``), into the
command line's flags (:func:`cli_message`).
"""

import json
import math
import re
import sys
from collections.abc import Callable

import numpy as np

__all__ = ["OPTION_FLAGS", "cli_message", "emit", "show_bar", "stage_printer", "to_jsonable"]

#: Library option names (``FitOptions`` fields, reader keywords) -> command-line flags.
OPTION_FLAGS = {
    "walkers": "--walkers",
    "ensembles": "--ensembles",
    "max_steps": "--max-steps",
    "chunk": "--chunk",
    "seed": "--seed",
    "likelihood": "--likelihood",
    "nu": "--nu",
    "det_prior_weight": "--det-prior-weight",
    "priors": "--priors",
    "phi_mode": "--phi-mode",
    "phi_samples": "--phi-samples",
    "moves": "--moves",
    "backend": "--backend",
    "resume": "--resume",
    "nbrdf_weights": "--nbrdf-weights",
    "model": "--model",
    "fresnel": "--fresnel",
    "metal": "--metal",
    "spectral": "--spectral",
    "free_wavelengths": "--free-wavelengths",
    "jobs": "--jobs",
    "scheduler": "--scheduler",
    "scheduler_file": "--scheduler-file",
    "run": "--run",
}
_KEYWORD = re.compile(r"\b(" + "|".join(OPTION_FLAGS) + r")=('[^']*'|\"[^\"]*\"|[^\s,;:)]+)")
_BARE = re.compile(r"(?<![-\w])(" + "|".join(k for k in OPTION_FLAGS if "_" in k) + r")\b")


def cli_message(text: str) -> str:
    """A library message in the command line's words: ``max_steps=100`` -> ``--max-steps 100``.

    Keyword forms ``name=value`` of :data:`OPTION_FLAGS` become ``--flag value`` (quotes
    dropped; ``=True`` gives the bare flag), and bare names with an underscore
    (``max_steps``) become their flag.

    Examples
    --------
    >>> cli_message("moves='surrogate' needs max_steps=101 or more: raise max_steps")
    '--moves surrogate needs --max-steps 101 or more: raise --max-steps'
    """

    def keyword(m: re.Match) -> str:
        flag, value = OPTION_FLAGS[m.group(1)], m.group(2).strip("'\"")
        return flag if value == "True" else f"{flag} {value}"

    text = _KEYWORD.sub(keyword, text)
    return _BARE.sub(lambda m: OPTION_FLAGS[m.group(1)], text)


def stage_printer(args) -> Callable[[str], None] | None:
    """The stage reporter of a command: ``bayesbrdf: MESSAGE`` lines on stderr.

    None (silent) with ``--quiet``. Stage lines go to stderr also with ``--json``, so stdout
    stays one JSON document.
    """
    if getattr(args, "quiet", False):
        return None

    def say(message: str) -> None:
        print(f"bayesbrdf: {message}", file=sys.stderr, flush=True)

    return say


def show_bar(args) -> bool:
    """Whether to draw progress bars: only on a terminal, and not with ``--quiet``."""
    if getattr(args, "quiet", False):
        return False
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False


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


def emit(args, payload: dict | list, text: str) -> None:
    """Print ``payload`` as JSON when ``args.json`` is set, else print ``text``."""
    if getattr(args, "json", False):
        json.dump(to_jsonable(payload), sys.stdout, indent=2, allow_nan=False)
        sys.stdout.write("\n")
    else:
        sys.stdout.write(text if text.endswith("\n") else text + "\n")
