"""Installed package versions, recorded beside results (demo manifests, benchmark runs)."""

from collections.abc import Iterable
from importlib import metadata


def installed_versions(distributions: Iterable[str]) -> dict[str, str]:
    """Each distribution's installed version (``"not installed"`` where it is missing), keyed by its name."""
    versions = {}
    for name in distributions:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions
