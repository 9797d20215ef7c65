"""Where the shared reference data are found (the data home), as arviz-base's ``get_data_home``.

The reference data (neural-BRDF weights, tabulated refractive indices, ...) are third-party
files kept outside the repository. :func:`get_data_home` finds their folder, in this order:

1. the ``data_home`` argument;
2. the environment variable :data:`ENV_VAR` (``BAYESBRDF_DATA``);
3. :func:`default_data_home`: a ``shared/data`` folder beside the checkout
   (``<repository root>/../shared/data``), when the package runs from a checkout and that
   folder exists.
"""

import os
from pathlib import Path

from bayesbrdf.core.errors import BadInput

__all__ = ["ENV_VAR", "default_data_home", "get_data_home"]

#: The environment variable naming the data home.
ENV_VAR = "BAYESBRDF_DATA"


def default_data_home() -> Path | None:
    """The data folder beside the checkout, if there is one.

    Returns
    -------
    pathlib.Path or None
        ``<repository root>/../shared/data`` when the package is imported from a checkout (a
        folder holding ``pyproject.toml`` above ``bayesbrdf/``) and that folder exists; None
        otherwise (e.g. for an installed wheel).
    """
    root = Path(__file__).resolve().parents[2]  # bayesbrdf/core/data.py -> repository root
    candidate = root.parent / "shared" / "data"
    if (root / "pyproject.toml").is_file() and candidate.is_dir():
        return candidate
    return None


def get_data_home(data_home: str | os.PathLike | None = None) -> Path:
    """The folder holding the shared reference data.

    Parameters
    ----------
    data_home : str or os.PathLike, optional
        An explicit folder; wins over the environment and the default.

    Returns
    -------
    pathlib.Path
        ``data_home`` if given, else ``$BAYESBRDF_DATA`` if set (and not empty), else
        :func:`default_data_home`. The folder exists.

    Raises
    ------
    BadInput
        When the chosen folder does not exist, or when none is given, set or found; the
        one-line message says how to fix it.

    See Also
    --------
    default_data_home : the fallback, a ``shared/data`` folder beside the checkout.

    Examples
    --------
    An explicit folder wins:

    >>> import tempfile
    >>> from bayesbrdf.core.data import get_data_home
    >>> with tempfile.TemporaryDirectory() as d:
    ...     get_data_home(d) == Path(d)
    True

    A folder that does not exist is refused, saying how to fix it:

    >>> get_data_home("/nonexistent/data")
    Traceback (most recent call last):
    ...
    bayesbrdf.core.errors.BadInput: data folder /nonexistent/data (given) does not exist; pass the folder holding the shared data

    Without an argument: ``$BAYESBRDF_DATA``, then ``shared/data`` beside the checkout.
    """  # noqa: E501
    if data_home is not None and str(data_home) != "":
        path, where, fix = Path(data_home), "given", "pass the folder holding the shared data"
    elif os.environ.get(ENV_VAR):
        path, where = Path(os.environ[ENV_VAR]), f"from {ENV_VAR}"
        fix = f"set {ENV_VAR} to the folder holding the shared reference data"
    else:
        found = default_data_home()
        if found is None:
            raise BadInput(
                f"no data folder: set {ENV_VAR}=/path/to/shared/data (the shared reference "
                "data), or put them in a shared/data folder beside the checkout"
            )
        return found
    if not path.is_dir():
        what = "is not a folder" if path.exists() else "does not exist"
        raise BadInput(f"data folder {path} ({where}) {what}; {fix}")
    return path
