"""The sources of a batch: paths, globs, folders, ``nbrdf:``/``synthetic:`` names and lists.

:func:`expand_sources` turns what a user gives into the list of sources: paths, globs, folders
(their ``*.binary``), ``nbrdf:NAME``, ``nbrdf:all``, ``synthetic:PRESET``, ``synthetic:all``
(fnmatch patterns after either prefix too) and ``@LIST`` (a text file, one source a line, ``#``
comments; relative paths are relative to the list's folder). :func:`source_key` is a source's
identity (absolute path for files).
"""

import fnmatch
import glob
import os
import re
from collections.abc import Sequence
from pathlib import Path

from bayesbrdf.core.errors import BadInput

__all__ = ["expand_sources", "source_key"]

_PREFIXES = ("nbrdf:", "synthetic:")
_GLOB_CHARS = re.compile(r"[*?\[]")


def source_key(source: str) -> str:
    """A source's identity: prefixed sources as written, files by absolute path."""
    if source.startswith(_PREFIXES):
        return source
    return os.path.abspath(source)


def _match_names(prefix: str, pattern: str, names: Sequence[str], what: str) -> list[str]:
    if pattern == "all":
        return [f"{prefix}{n}" for n in names]
    if _GLOB_CHARS.search(pattern):
        hits = [n for n in names if fnmatch.fnmatchcase(n, pattern)]
        if not hits:
            raise BadInput(f"{prefix}{pattern}: no {what} matches the pattern")
        return [f"{prefix}{n}" for n in hits]
    if pattern not in names:
        import difflib

        close = difflib.get_close_matches(pattern, names, n=4, cutoff=0.6)
        hint = f"close matches: {', '.join(close)}" if close else f"{len(names)} known"
        raise BadInput(f"{prefix}{pattern}: unknown {what} ({hint}; {prefix}all for all)")
    return [f"{prefix}{pattern}"]


def _expand_path(spec: str) -> list[str]:
    if _GLOB_CHARS.search(spec):
        hits = sorted(p for p in glob.glob(spec, recursive=True) if os.path.isfile(p))
        if not hits:
            raise BadInput(f"{spec}: no file matches the pattern")
        return hits
    if os.path.isdir(spec):
        hits = sorted(str(p) for p in Path(spec).glob("*.binary") if p.is_file())
        if not hits:
            raise BadInput(f"{spec}: folder holds no .binary file")
        return hits
    if not os.path.exists(spec):
        raise BadInput(
            f"{spec}: no such file; a source is a MERL .binary path, a glob, a folder, "
            "nbrdf:NAME, synthetic:PRESET or @LIST"
        )
    return [spec]


def expand_sources(
    specs: Sequence[str], *, nbrdf_weights: str | os.PathLike | None = None
) -> list[str]:
    """Expand source arguments into a list of distinct sources, in order.

    Parameters
    ----------
    specs : sequence of str
        Paths, globs, folders, ``nbrdf:NAME|PATTERN|all``, ``synthetic:PRESET|PATTERN|all``
        and ``@LIST`` files.
    nbrdf_weights : path, optional
        Weights file of ``nbrdf:`` names (default through ``BAYESBRDF_DATA``).

    Returns
    -------
    list of str
        Sources for :func:`bayesbrdf.io.sources.open_source`; duplicates (same
        :func:`source_key`) dropped.

    Raises
    ------
    BadInput
        A name, file, pattern or list that matches nothing, or no source at all.
    """
    cache: dict[str, list[str]] = {}

    def names(prefix: str) -> list[str]:
        if prefix not in cache:
            if prefix == "nbrdf:":
                from bayesbrdf.io.nbrdf import nbrdf_names, nbrdf_weights_path

                cache[prefix] = nbrdf_names(nbrdf_weights_path(nbrdf_weights))
            else:
                from bayesbrdf.io.synthetic import PRESETS

                cache[prefix] = list(PRESETS)
        return cache[prefix]

    def expand(spec: str, depth: int) -> list[str]:
        spec = spec.strip()
        if not spec:
            raise BadInput("empty source; give a path, nbrdf:NAME, synthetic:PRESET or @LIST")
        if spec.startswith("@"):
            return expand_list(spec[1:], depth)
        for prefix, what in (("nbrdf:", "neural-BRDF material"), ("synthetic:", "preset")):
            if spec.startswith(prefix):
                pattern = spec[len(prefix) :]
                if not pattern:
                    raise BadInput(f"{spec!r}: no name after {prefix}")
                return _match_names(prefix, pattern, names(prefix), what)
        return _expand_path(spec)

    def expand_list(path: str, depth: int) -> list[str]:
        if depth > 4:
            raise BadInput(f"@{path}: source lists nested more than 4 deep")
        p = Path(path)
        try:
            lines = p.read_text(encoding="utf-8").splitlines()
        except (OSError, UnicodeDecodeError) as e:
            reason = getattr(e, "strerror", None) or type(e).__name__
            raise BadInput(f"@{path}: cannot read the source list ({reason})") from None
        out = []
        for line in lines:
            entry = line.split("#", 1)[0].strip() if not line.lstrip().startswith("@") else line
            entry = entry.strip()
            if not entry:
                continue
            if not entry.startswith((*_PREFIXES, "@")) and not os.path.isabs(entry):
                entry = os.path.normpath(os.path.join(p.parent, entry))
            out += expand(entry, depth + 1)
        if not out:
            raise BadInput(f"@{path}: the source list names no source")
        return out

    seen: set[str] = set()
    result = []
    for spec in specs:
        for source in expand(spec, 0):
            key = source_key(source)
            if key not in seen:
                seen.add(key)
                result.append(source)
    if not result:
        raise BadInput("no sources matched; give paths, nbrdf:NAME, synthetic:PRESET or @LIST")
    return result
