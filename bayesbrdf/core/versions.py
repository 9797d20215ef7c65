"""What a result was computed with, for its provenance: package versions and the git commit."""

import subprocess
from collections.abc import Iterable
from pathlib import Path

__all__ = ["git_commit", "package_versions"]


def package_versions(packages: Iterable[str]) -> dict[str, str]:
    """``{"bayesbrdf": version, package: version or "absent", ...}``.

    Examples
    --------
    >>> from bayesbrdf.core.versions import package_versions
    >>> sorted(package_versions(["numpy", "no-such-package"]).items())[1:]
    [('no-such-package', 'absent'), ('numpy', ...)]
    """
    from importlib import metadata

    import bayesbrdf

    out = {"bayesbrdf": bayesbrdf.__version__}
    for pkg in packages:
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "absent"
    return out


def git_commit(*, short: bool = False) -> str:
    """The commit of the checkout bayesbrdf runs from, ``+dirty`` if its code differs from it.

    Only the package, tests and scripts count as code (a results/ file a run is rewriting does
    not make it dirty). ``"unknown"`` outside a git checkout (an installed wheel).

    Parameters
    ----------
    short : bool, default False
        Abbreviated hash (``git rev-parse --short``).
    """
    root = Path(__file__).resolve().parents[2]

    def git(*args: str) -> str:
        return subprocess.run(
            ["git", "-C", str(root), *args],
            capture_output=True, text=True, timeout=10, check=True,
        ).stdout.strip()  # fmt: skip

    try:
        head = git("rev-parse", *(["--short"] if short else []), "HEAD")
        dirty = git(
            "status", "--porcelain", "--untracked-files=no", "--", "bayesbrdf", "tests", "scripts"
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("+dirty" if dirty else "") if head else "unknown"
