"""The outside services some tests need (PostgreSQL, Chromium, docker-compose): locally a
test skips, with the reason, where one is missing; in CI (`CI=true`) it fails instead, as a
green run there must mean every test ran."""

from __future__ import annotations

import os

import pytest


def in_ci() -> bool:
    """CI=true, as CI services set it: every service the suite uses must be there."""
    return os.environ.get("CI", "").strip().lower() in ("true", "1", "yes")


def require(service: str, problem: str | None) -> None:
    """Go on when problem is None; else skip locally and fail in CI, naming what is missing."""
    if problem is None:
        return
    if in_ci():
        pytest.fail(f"CI requires {service}: {problem}", pytrace=False)
    pytest.skip(f"{service}: {problem}")
