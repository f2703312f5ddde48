"""Server settings, from BTFSCAN_* environment variables (or the `btfscan serve` flags that set them).

Contract: `Settings()` reads and checks them; `anonymous_read` left unset opens reading to anonymous users
only when the server binds to a loopback address.
"""

from __future__ import annotations

import ipaddress
from pathlib import Path

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="BTFSCAN_", extra="ignore")

    database_url: str = Field("sqlite:///btfscan.db", description="the archive's database (SQLAlchemy URL)")
    archive: str = Field(
        "archive", description="the archive: a folder (one dataset folder per scan) or s3://bucket/prefix"
    )
    archive_cache: Path | None = Field(
        None, description="an archive in object storage: its working copy on this machine (default under ~/.cache)"
    )
    config: Path | None = Field(None, description="the rig configuration (TOML); unset: the embedded simulated rig")
    host: str = Field("127.0.0.1", description="the address to serve on")
    port: int = Field(8000, ge=1, le=65535, description="the port to serve on")
    workers: bool = Field(True, description="run one worker per configured rig beside the server")
    worker_threads: bool = Field(
        False,
        description="run those workers on threads of the server's process, not each in a process of its own "
        "(requests then share an interpreter with the scans)",
    )
    anonymous_read: bool | None = Field(
        None, description="let anyone read without a key; unset: only when bound to a loopback address"
    )
    static: Path | None = Field(None, description="the built dashboard (frontend/dist); unset: next to the repository")
    event_poll_s: float = Field(0.05, gt=0, le=5, description="seconds between event polls on SQLite")
    command_wait_s: float = Field(30.0, gt=0, description="seconds the API waits for a rig command's outcome")
    max_upload_mb: int = Field(2048, gt=0, description="the largest import upload, in MB (other bodies: 16 MB)")
    reconcile: bool = Field(True, description="check the archive against the database on start")
    forwarded_allow_ips: str = Field(
        "127.0.0.1",
        description="the reverse proxies (addresses or networks, comma-separated) whose X-Forwarded-For and "
        "X-Forwarded-Proto the server believes; anyone else's are ignored",
    )

    @field_validator("forwarded_allow_ips")
    @classmethod
    def _proxies(cls, value: str) -> str:
        items = [v.strip() for v in value.split(",") if v.strip()]
        for item in items:
            if item == "*":
                raise ValueError("'*' would believe any client's forwarded headers; name the proxy's address")
            try:
                ipaddress.ip_network(item, strict=False)
            except ValueError:
                raise ValueError(f"{item!r} is not an IP address or network") from None
        return ",".join(items)

    @field_validator("archive", mode="before")
    @classmethod
    def _archive_text(cls, value: object) -> object:
        return str(value) if isinstance(value, Path) else value  # a folder given as a path

    def reading_is_open(self) -> bool:
        if self.anonymous_read is not None:
            return self.anonymous_read
        return is_loopback(self.host)


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
