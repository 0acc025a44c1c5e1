"""constraints.txt against pyproject.toml: `make setup` installs the pinned versions, so every
dependency the project names must be pinned there, within the range pyproject.toml allows, and
the venv running the suite must hold those versions (else `make setup` did not apply them)."""

from __future__ import annotations

from importlib import metadata
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]


def pins() -> dict[str, Version]:
    found: dict[str, Version] = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            name, sep, version = line.partition("==")
            assert sep and version, f"constraints.txt: {line!r} is not name==version"
            found[canonicalize_name(name)] = Version(version)
    return found


def named_requirements() -> list[Requirement]:
    """pyproject.toml's dependencies and extras, as the installed package's metadata holds them
    (`make setup` reinstalls whenever pyproject.toml changes)."""
    return [Requirement(r) for r in metadata.requires("pipeline") or []]


def test_every_named_dependency_is_pinned_within_its_range():
    pinned = pins()
    for requirement in named_requirements():
        name = canonicalize_name(requirement.name)
        assert name in pinned, f"{requirement.name} is not in constraints.txt: run make lock"
        assert requirement.specifier.contains(pinned[name], prereleases=True), (
            f"constraints.txt pins {name}=={pinned[name]} outside pyproject's {requirement}"
        )


def test_the_venv_holds_the_pinned_versions():
    pinned = pins()
    for requirement in named_requirements():
        name = canonicalize_name(requirement.name)
        installed = Version(metadata.version(requirement.name))
        assert installed.public == pinned[name].public, (
            f"{name} {installed} installed, constraints.txt pins {pinned[name]}: run make setup"
        )
