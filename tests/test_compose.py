"""docker-compose.yml: the multi-machine deployment validates and names every service.

No Docker engine runs here, so the file is checked by docker-compose's own
validator (`docker-compose config`, Debian's docker-compose, which the README's
test command installs) rather than started.
"""

import os
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml
from fixtures_services import require

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = shutil.which("docker-compose")


@pytest.fixture(autouse=True)
def _compose_installed():
    missing = "not installed (the README's test command installs it)"
    require("docker-compose", None if COMPOSE else missing)


def config(**env: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [COMPOSE, "-f", str(ROOT / "docker-compose.yml"), "config"],
        capture_output=True,
        text=True,
        env={**{k: v for k, v in os.environ.items() if k != "EXAMPC_API_TOKEN"}, **env},
        cwd=ROOT,
    )


def test_compose_file_validates_with_every_service():
    result = config(EXAMPC_API_TOKEN="secret")
    assert result.returncode == 0, result.stderr
    spec = yaml.safe_load(result.stdout)
    services = spec["services"]
    assert set(services) == {"db", "scheduler", "dask-worker", "api", "worker", "dashboard"}
    for name in ("scheduler", "dask-worker", "api", "worker", "dashboard"):
        assert services[name]["build"]["context"] == str(ROOT)  # built from our Dockerfile
        assert services[name]["environment"]["EXAMPC_DASK_ADDRESS"] == "tcp://scheduler:8786"
        assert services[name]["environment"]["EXAMPC_DATABASE_URL"].startswith("postgresql")
    for name in ("db", "scheduler", "api", "dashboard"):
        assert services[name]["healthcheck"]["test"], name
    assert "db-data" in spec["volumes"]
    assert services["db"]["volumes"][0].startswith("db-data:/var/lib/postgresql/data")
    assert (ROOT / "Dockerfile").read_text().count("FROM ") == 1


def test_compose_refuses_to_run_without_a_write_token():
    result = config()
    assert result.returncode != 0
    assert "set EXAMPC_API_TOKEN" in result.stderr


def test_the_image_copies_every_installed_package_folder():
    # The image installs from the folders it copies: one left out is an import error there.
    import tomllib

    folders = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-dir"
    ].values()
    copied = {
        line.split()[1] for line in (ROOT / "Dockerfile").read_text().splitlines()
        if line.startswith("COPY ")
    }  # fmt: skip
    assert {"exampc", *folders} <= copied, f"not copied: { ({'exampc', *folders} - copied) }"
