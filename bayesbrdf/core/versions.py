"""The installed versions of the packages a result depends on, for its provenance."""

from collections.abc import Iterable

__all__ = ["package_versions"]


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
