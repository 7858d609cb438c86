"""The service's configuration, from EXAMPC_* environment variables (or a .env file).

One class for the whole service, read by the store, workers, API and command line; a layer
of its own below them all, so that no shell holds another's settings.
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path

from pydantic import SecretStr, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from exampc import API_PREFIX


class Settings(BaseSettings):
    """data_dir: where the embedded SQLite file lives. database_url: SQLAlchemy URL
    (default `sqlite:///<data_dir>/exampc.db`). dask_address: scheduler of an
    existing Dask cluster (default: a local cluster sized to the machine).
    heartbeat_s / stale_after_s: a worker's heartbeat period and the silence (s)
    after which another worker takes its job over. poll_s: idle worker's wait (s).

    REST API: api_host / api_port: where `exampc api` binds (loopback by default).
    api_token: the bearer token that writes (uploads, simulations, training,
    cancel) need; with none set, writes are refused. api_private_reads: reads
    need the token too. upload_max_bytes: largest log file an upload may carry.
    model_cache_size: trained models kept loaded in the API process.

    Request limits of the API (beyond them: 422 or 413, naming the limit):
    max_instance_times: instances x times one prediction or lookahead request may ask
    for. json_max_bytes: largest JSON request body (bytes). explanations_kept: SHAP
    results each loaded model keeps, least recently used evicted first, for posted
    feature vectors and, apart from them, for stored instances.
    """

    model_config = SettingsConfigDict(env_prefix="EXAMPC_", env_file=".env", extra="ignore")

    data_dir: Path = Path("data")
    database_url: str | None = None
    dask_address: str | None = None
    heartbeat_s: float = 2.0
    stale_after_s: float = 15.0
    poll_s: float = 1.0
    api_host: str = "127.0.0.1"
    api_port: int = 8000
    api_token: SecretStr | None = None
    api_private_reads: bool = False
    upload_max_bytes: int = 64 * 1024 * 1024
    model_cache_size: int = 32
    max_instance_times: int = 100_000
    json_max_bytes: int = 4 * 1024 * 1024  # a simulation's track_csv may carry 2 MB
    explanations_kept: int = 512

    @model_validator(mode="after")
    def _token_from_file(self) -> Settings:
        # The token `exampc up` created is the one in force when none is configured.
        if self.api_token is None and self.token_file.is_file():
            token = self.token_file.read_text().strip()
            self.api_token = SecretStr(token) if token else None
        return self

    @property
    def token_file(self) -> Path:
        """Where `exampc up` keeps the write token it created (owner-only)."""
        return self.data_dir / "api-token"

    @property
    def api_url(self) -> str:
        """The REST API that `exampc api` serves with these settings, as clients call it."""
        return f"http://{self.api_host}:{self.api_port}{API_PREFIX}"

    @property
    def url(self) -> str:
        """The database URL in force."""
        return self.database_url or f"sqlite:///{self.data_dir / 'exampc.db'}"


def ensure_api_token(settings: Settings) -> tuple[str, bool]:
    """The write token in force, creating one in the data folder when none exists.

    Returns the token and whether it was just created. The file is the owner's only.
    """
    if settings.api_token is not None:
        return settings.api_token.get_secret_value(), False
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    token = secrets.token_urlsafe(32)
    fd = os.open(settings.token_file, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as out:
        out.write(token + "\n")
    settings.api_token = SecretStr(token)
    return token, True


def get_settings() -> Settings:
    """Settings read afresh from the environment."""
    return Settings()
