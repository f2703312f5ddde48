"""The docker-compose deployment, checked as far as this machine can (no container engine here): the
services, health checks, volumes and secrets it must have, and the refusal of placeholder secrets."""

from __future__ import annotations

import ipaddress
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from btfscan.api.settings import Settings
from btfscan.rig.config import load_config
from btfscan.store.db import PlaceholderSecret, check_secrets

ROOT = Path(__file__).resolve().parents[1]
EXE = str(Path(sys.executable).parent / "btfscan")


def test_compose_runs_postgres_the_api_and_a_worker_per_configured_rig() -> None:
    compose = yaml.safe_load((ROOT / "docker-compose.yml").read_text(encoding="utf-8"))
    services = compose["services"]
    rigs = [spec.name for spec in load_config(ROOT / "deploy" / "rigs.toml")]
    assert {"db", "migrate", "api"} <= set(services)
    assert sorted(name.removeprefix("worker-") for name in services if name.startswith("worker-")) == sorted(rigs)
    for name in ("db", "api", *(f"worker-{r}" for r in rigs)):
        assert services[name]["healthcheck"]["test"], name
    assert set(compose["volumes"]) == {"pgdata", "archive", "objects", "caddy"}
    api = services["api"]
    assert "--no-workers" in api["command"]
    assert api["depends_on"]["migrate"]["condition"] == "service_completed_successfully"
    env = api["environment"]
    assert "${POSTGRES_PASSWORD:?" in env["BTFSCAN_DATABASE_URL"]  # no default: compose refuses to start without
    assert env["BTFSCAN_REQUIRE_SECRETS"] == "1"
    known = {f"BTFSCAN_{name.upper()}" for name in Settings.model_fields} | {"BTFSCAN_REQUIRE_SECRETS"}
    aws = {"AWS_ENDPOINT_URL", "AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY", "AWS_REGION"}  # an s3:// archive's
    assert set(env) <= known | aws
    assert aws <= set(env)
    # the archive in MinIO on the s3 profile, its bucket made once; the folder volume stays the default
    assert env["BTFSCAN_ARCHIVE"] == "${BTFSCAN_ARCHIVE:-/archive}"
    for name in ("minio", "bucket"):
        assert services[name]["profiles"] == ["s3"]
    assert "mc mb --ignore-existing lab/btfscan" in services["bucket"]["entrypoint"][-1]
    assert services["bucket"]["depends_on"]["minio"]["condition"] == "service_healthy"
    assert env["AWS_ENDPOINT_URL"] == "${AWS_ENDPOINT_URL:-http://minio:9000}"

    for r in rigs:
        command = services[f"worker-{r}"]["command"]
        assert command[:4] == ["btfscan", "worker", "--rig", r]


def test_the_lab_reaches_the_server_by_https_through_the_proxy_only() -> None:
    compose = yaml.safe_load((ROOT / "docker-compose.yml").read_text(encoding="utf-8"))
    services = compose["services"]
    proxy, api = services["proxy"], services["api"]
    assert proxy["image"].startswith("caddy:")
    assert "443:443" in proxy["ports"]
    assert "./deploy/Caddyfile:/etc/caddy/Caddyfile:ro" in proxy["volumes"]
    assert all(p.startswith("127.0.0.1:") for p in api["ports"])  # the API's port: this host's loopback only
    # the server believes forwarded headers from the proxy's fixed address alone
    address = proxy["networks"]["default"]["ipv4_address"]
    assert api["environment"]["BTFSCAN_FORWARDED_ALLOW_IPS"] == address
    subnet = compose["networks"]["default"]["ipam"]["config"][0]["subnet"]
    assert ipaddress.ip_address(address) in ipaddress.ip_network(subnet)
    Settings(forwarded_allow_ips=address)  # what the server accepts
    caddyfile = (ROOT / "deploy" / "Caddyfile").read_text(encoding="utf-8")
    site = caddyfile[caddyfile.index("{$BTFSCAN_HOST") :]
    for line in (
        "tls {$BTFSCAN_TLS:internal}",
        'header Strict-Transport-Security "max-age=31536000',
        "reverse_proxy api:8000",
    ):
        assert line in site, line


@pytest.mark.parametrize("password", ["change-me", "postgres", ""])
def test_placeholder_secrets_are_refused(password: str, monkeypatch: pytest.MonkeyPatch) -> None:
    url = f"postgresql+psycopg://btfscan:{password}@db:5432/btfscan"
    monkeypatch.setenv("BTFSCAN_REQUIRE_SECRETS", "1")
    with pytest.raises(PlaceholderSecret, match="set POSTGRES_PASSWORD"):
        check_secrets(url)
    check_secrets("postgresql+psycopg://btfscan:k7#Qz1-long-random@db:5432/btfscan")
    monkeypatch.delenv("BTFSCAN_REQUIRE_SECRETS")
    check_secrets(url)  # the local default asks for nothing


def test_the_server_refuses_to_start_on_a_placeholder_secret() -> None:
    env = {**os.environ, "BTFSCAN_REQUIRE_SECRETS": "1"}
    url = "postgresql+psycopg://btfscan:change-me@127.0.0.1:5432/btfscan"
    for args in (["serve", "--url", url], ["worker", "--rig", "sim", "--url", url]):
        r = subprocess.run([EXE, *args], capture_output=True, text=True, timeout=60, env=env)
        assert r.returncode == 2, r.stderr
        assert "placeholder" in r.stderr
