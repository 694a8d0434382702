"""The declared dependency floors are versions that provide what seajax calls."""

import tomllib
from importlib.metadata import version
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]

# lower limits known to be needed: jax.shard_map with `check_vma` (JAX 0.7), diffrax 0.7
# and equinox 0.13 (the versions the code was written against), numpy 2 / scipy 1.14 (JAX 0.10)
NEEDED = {"jax": "0.7.0", "jaxlib": "0.7.0", "diffrax": "0.7.0", "equinox": "0.13.0",
          "optimistix": "0.1.0", "numpy": "2.0", "scipy": "1.14"}


def _floors():
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    out = {}
    for d in deps:
        req = Requirement(d)
        lows = [Version(s.version) for s in req.specifier if s.operator == ">="]
        out[req.name] = max(lows) if lows else None
    return out


@pytest.mark.parametrize("name", sorted(NEEDED))
def test_floor_is_not_below_what_the_code_needs(name):
    floor = _floors()[name]
    assert floor is not None, f"{name} has no lower bound"
    assert floor >= Version(NEEDED[name]), f"{name}>={floor} admits versions without needed APIs"


def test_installed_versions_meet_the_floors():
    for name, floor in _floors().items():
        if floor is not None:
            assert Version(version(name)) >= floor, (name, version(name), floor)


def test_installed_versions_meet_the_requirements():
    """Every specifier, exclusions included (ml_dtypes 0.7.0 is excluded for its import time)."""
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    for d in deps:
        req = Requirement(d)
        assert req.specifier.contains(version(req.name), prereleases=True), (
            f"{req.name} {version(req.name)} is installed; pyproject.toml asks for {d!r}")


def test_jax_has_the_apis_called():
    import inspect

    import jax

    assert "check_vma" in inspect.signature(jax.shard_map).parameters
