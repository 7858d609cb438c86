"""What CI runs is what a new user runs: the README's test command is `.ci/run`'s, the pins
agree with pyproject.toml, and in CI a missing service fails the run instead of skipping."""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from fixtures_api import free_port

ROOT = Path(__file__).resolve().parents[1]


def _pins():
    spec = importlib.util.spec_from_file_location("pins", ROOT / ".ci" / "pins.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_pins_agree_with_pyproject():
    assert _pins().disagreements() == []


def test_the_pin_check_names_a_missing_pin_and_one_outside_the_range(tmp_path, monkeypatch):
    pins = _pins()
    lines = pins.CONSTRAINTS.read_text().splitlines()
    changed = [
        "numpy==1.0.0" if re.match(r"numpy==", line, re.I) else line
        for line in lines
        if not re.match(r"fastapi==", line, re.I)
    ]
    monkeypatch.setattr(pins, "CONSTRAINTS", tmp_path / "constraints.txt")
    pins.CONSTRAINTS.write_text("\n".join(changed) + "\n")
    problems = pins.disagreements()
    assert "numpy: pinned 1.0.0, outside pyproject.toml's >=1.26" in problems
    assert any(p.startswith("fastapi: required by pyproject.toml") for p in problems)


def test_ci_runs_the_readme_test_command_verbatim():
    readme = (ROOT / "README.md").read_text()
    section = readme.split("Run the whole test suite", 1)[1]
    command = re.search(r"```sh\n(.+?)\n```", section, re.S).group(1).strip()
    ci = (ROOT / ".ci" / "run").read_text().strip().splitlines()
    assert ci[-1] == command
    assert "-c constraints.txt" in command and "python -m venv" in command


PG_TEST = """
from fixtures_store import empty_url_fixture  # noqa: F401
import pytest


@pytest.mark.parametrize("empty_url", ["postgresql"], indirect=True)
def test_on_postgres(empty_url):
    assert empty_url.startswith("postgresql")
"""


def _postgres_test(tmp_path: Path, ci: bool) -> subprocess.CompletedProcess:
    """A test on the suite's PostgreSQL fixture, the server pointed at a port nobody serves."""
    (tmp_path / "test_pg.py").write_text(PG_TEST)
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    env["EXAMPC_TEST_POSTGRES"] = f"postgresql+psycopg://postgres@127.0.0.1:{free_port()}"
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "tests"), env.get("PYTHONPATH", "")])
    if ci:
        env["CI"] = "true"
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-rfEs", "test_pg.py"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.mark.parametrize("ci", [False, True], ids=["locally", "in CI"])
def test_a_missing_postgres_skips_locally_and_fails_in_ci(tmp_path, ci):
    result = _postgres_test(tmp_path, ci)
    out = result.stdout + result.stderr
    if ci:
        assert result.returncode == 1, out
        assert "CI requires PostgreSQL: no server answers at" in out
        assert re.search(r"\b1 error\b", out), out
    else:
        assert result.returncode == 0, out
        assert "SKIPPED" in out and "PostgreSQL: no server answers at" in out
        assert re.search(r"\b1 skipped\b", out), out
