"""A fresh machine installs what the suite was last run with.

scripts/test (the README's test command, and so .ci/run) installs from constraints.txt, which
pins every package; the pins must satisfy pyproject.toml's bounds, and the bounds must exclude
what is known to break (pytest 9.2.0 breaks schemathesis 4.32's pytest plugin).
"""
from __future__ import annotations

import re
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

tomllib = pytest.importorskip("tomllib")
ROOT = Path(__file__).resolve().parent.parent


def pins() -> dict[str, Version]:
    out = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, sep, ver = line.partition("==")
            assert sep, f"constraints.txt: {line!r} is not pinned with =="
            out[canonicalize_name(name)] = Version(ver)
    return out


def requirements() -> list[Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = list(project["dependencies"]) + list(project["optional-dependencies"]["test"])
    return [Requirement(r) for r in reqs]


def test_every_requirement_is_pinned_within_its_bounds():
    p = pins()
    for req in requirements():
        name = canonicalize_name(req.name)
        assert name in p, f"{req.name} is not in constraints.txt (bash scripts/lock)"
        assert req.specifier.contains(p[name], prereleases=True), \
            f"constraints.txt pins {req.name}=={p[name]}, outside pyproject.toml's {req.specifier}"


def test_bounds_exclude_the_pytest_that_breaks_schemathesis():
    spec = next(r.specifier for r in requirements() if r.name == "pytest")
    assert not spec.contains(Version("9.2.0")), f"pytest {spec} admits 9.2.0"


def test_the_test_command_installs_from_the_constraints():
    script = (ROOT / "scripts" / "test").read_text()
    installs = [ln for ln in script.splitlines() if re.search(r"pip install", ln) and not ln.lstrip().startswith("#")]
    assert installs and all("-c constraints.txt" in ln for ln in installs), installs
    assert "scripts/test" in (ROOT / ".ci" / "run").read_text()
