"""Server settings, from BTFSCAN_* environment variables (or the `btfscan serve` flags that set them).

Contract: `Settings()` reads and checks them; `anonymous_read` left unset opens reading to anonymous users
only when the server binds to a loopback address.
"""

from __future__ import annotations

import ipaddress
from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="BTFSCAN_", extra="ignore")

    database_url: str = "sqlite:///btfscan.db"
    archive: Path = Path("archive")
    config: Path | None = None  # rig configuration (TOML); None: the embedded simulated rig
    host: str = "127.0.0.1"
    port: int = Field(8000, ge=1, le=65535)
    workers: bool = True  # run one worker per configured rig inside the server process
    anonymous_read: bool | None = None
    static: Path | None = None  # the built dashboard (frontend/dist); None: look next to the repository
    event_poll_s: float = Field(0.05, gt=0, le=5)
    command_wait_s: float = Field(30.0, gt=0)
    max_upload_mb: int = Field(2048, gt=0)
    reconcile: bool = True  # check the archive against the database on start (reads every scan's folder)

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
