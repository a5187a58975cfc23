"""Settings from the environment (prefix GTP_), with defaults that work on a fresh machine."""

from __future__ import annotations

from functools import lru_cache

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Every setting of the service; each is read from the environment variable GTP_<NAME>."""

    model_config = SettingsConfigDict(env_prefix="GTP_", extra="ignore")

    database_url: str = Field(
        "sqlite:///./gtp.db",
        description="SQLAlchemy URL: sqlite:///path.db (default, a file in the working folder) "
        "or postgresql+psycopg://user:password@host:port/dbname",
    )
    api_key: str | None = Field(
        None,
        description="When set, writes (POST /parts, DELETE /objects/{id}) need 'Authorization: Bearer <key>'",
    )
    max_upload_bytes: int = Field(
        50_000_000, gt=0, description="Largest accepted mesh upload, in bytes (413 above)"
    )
    max_faces: int = Field(
        200_000, gt=0, description="Largest accepted face count of an uploaded mesh (422 above)"
    )
    seed: int = Field(
        0, description="Seed of every random step (segmentation, grasp sampling): same input, same output"
    )
    grasps_per_part: int = Field(
        64, ge=0, le=1024, description="Default grasps stored per part by POST /parts"
    )
    sqlite_busy_timeout_ms: int = Field(
        30_000, ge=0, description="How long a SQLite writer waits for the write lock before failing"
    )
    auto_migrate: bool = Field(True, description="`gtp serve` applies pending migrations before serving")
    log_level: str = Field("info", description="Log level of the server: debug, info, warning, error")

    @property
    def database_kind(self) -> str:
        """'sqlite' or 'postgresql'."""
        return "sqlite" if self.database_url.startswith("sqlite") else "postgresql"


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The settings of this process, read once."""
    return Settings()
