"""The pinned versions a new user installs and CI tests (constraints.txt), kept in step
with pyproject.toml.

    python .ci/pins.py          check: every requirement of exampc[all,test] and of
                                its dependencies has a pin, and each pin satisfies
                                the range pyproject.toml asks for; exit 1 naming what
                                disagrees
    python .ci/pins.py --write  pin what this environment has installed (run it after
                                a full suite passed with it)

The closure of requirements is read from the installed distributions' metadata, so
the check needs `pip install -e ".[all,test]"` done first.
"""

from __future__ import annotations

import sys
import tomllib
from importlib import metadata
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parent.parent
CONSTRAINTS = ROOT / "constraints.txt"
EXTRAS = ("all", "test")
HEADER = (
    "# The versions the whole test suite has passed with; `pip install -c constraints.txt`.\n"
    "# Regenerate with `python .ci/pins.py --write`, checked by `python .ci/pins.py`.\n"
)


def project_requirements() -> tuple[str, list[Requirement]]:
    """(project name, its requirements with EXTRAS selected, self-references expanded)."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    name = canonicalize_name(project["name"])
    optional = project.get("optional-dependencies", {})
    wanted, seen, found = list(EXTRAS), set(), [Requirement(r) for r in project["dependencies"]]
    while wanted:
        extra = wanted.pop()
        if extra in seen:
            continue
        seen.add(extra)
        for line in optional[extra]:
            req = Requirement(line)
            if canonicalize_name(req.name) == name:
                wanted.extend(req.extras)
            else:
                found.append(req)
    return name, found


def closure(direct: list[Requirement]) -> dict[str, str]:
    """{canonical name: installed version} of direct and every dependency they pull in."""
    installed: dict[str, str] = {}
    todo = [(req, frozenset(req.extras)) for req in direct]
    visited: set[tuple[str, frozenset]] = set()
    while todo:
        req, extras = todo.pop()
        key = (canonicalize_name(req.name), extras)
        if key in visited:
            continue
        visited.add(key)
        try:
            dist = metadata.distribution(req.name)
        except metadata.PackageNotFoundError:
            sys.exit(f"{req.name} is not installed: pip install -e '.[all,test]' first")
        installed[key[0]] = dist.version
        for line in dist.requires or []:
            sub = Requirement(line)
            environments = [{"extra": e} for e in extras] or [{"extra": ""}]
            if sub.marker is None or any(sub.marker.evaluate(env) for env in environments):
                todo.append((sub, frozenset(sub.extras)))
    return installed


def read_pins() -> dict[str, Version]:
    """{canonical name: pinned version} of constraints.txt."""
    pins = {}
    for number, line in enumerate(CONSTRAINTS.read_text().splitlines(), 1):
        line = line.split("#")[0].strip()
        if not line:
            continue
        req = Requirement(line)
        exact = [s for s in req.specifier if s.operator == "=="]
        if len(exact) != 1 or len(req.specifier) != 1:
            sys.exit(f"constraints.txt, line {number}: {line!r} is not one exact pin (name==x.y)")
        pins[canonicalize_name(req.name)] = Version(exact[0].version)
    return pins


def disagreements() -> list[str]:
    """What keeps constraints.txt and pyproject.toml from agreeing, one line each."""
    name, direct = project_requirements()
    pins = read_pins()
    problems = []
    if name in pins:
        problems.append(f"constraints.txt pins the project itself ({name})")
    for req in direct:
        pin = pins.get(canonicalize_name(req.name))
        if pin is None:
            problems.append(f"{req.name}: required by pyproject.toml ({req}) but not pinned")
        elif not req.specifier.contains(pin, prereleases=True):
            problems.append(f"{req.name}: pinned {pin}, outside pyproject.toml's {req.specifier}")
    for dep in sorted(set(closure(direct)) - set(pins)):
        problems.append(f"{dep}: installed as a dependency of exampc[all,test] but not pinned")
    return problems


def write() -> None:
    _, direct = project_requirements()
    spelled = (d.metadata["Name"] for d in metadata.distributions())
    names = {canonicalize_name(n): n for n in spelled}
    lines = [f"{names[n]}=={v}" for n, v in sorted(closure(direct).items())]
    CONSTRAINTS.write_text(HEADER + "\n".join(lines) + "\n")
    print(f"pinned {len(lines)} distributions in {CONSTRAINTS}")


if __name__ == "__main__":
    if sys.argv[1:] == ["--write"]:
        write()
    else:
        problems = disagreements()
        print("\n".join(problems) or f"{CONSTRAINTS.name} agrees with pyproject.toml")
        sys.exit(1 if problems else 0)
