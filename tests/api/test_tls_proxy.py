"""Behind a TLS proxy: `btfscan serve` believes X-Forwarded-Proto and -For from the proxy's address only, and
then marks the session cookie Secure and tells browsers to use HTTPS only (HSTS); the same headers from any
other address change nothing; a proxy list that would trust everyone, or is no address, is refused at start."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from btfscan.cli import main

EXE = str(Path(sys.executable).parent / "btfscan")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def served(tmp_path: Path) -> Iterator[tuple[str, str]]:
    url = f"sqlite:///{tmp_path / 'lab.db'}"
    subprocess.run([EXE, "db", "--url", url, "upgrade"], check=True, capture_output=True)
    made = subprocess.run([EXE, "keys", "--url", url, "create", "--role", "viewer"], check=True, capture_output=True)
    key = made.stdout.decode().strip().split("\n")[-1]
    port = free_port()
    command = [EXE, "serve", "--port", str(port), "--url", url, "--archive", str(tmp_path / "archive"), "--no-workers"]
    server = subprocess.Popen([*command, "--forwarded-allow-ips", "127.0.0.1"], stdout=subprocess.DEVNULL)
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                if httpx.get(f"{base}/api/health", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert server.poll() is None, "the server exited"
            assert time.monotonic() < deadline, "the server did not start"
            time.sleep(0.1)
        yield base, key
    finally:
        server.terminate()
        server.wait(30)


def session_from(source: str, base: str, key: str) -> httpx.Response:
    """POST /api/session from the local address `source`, saying it came by HTTPS for a client elsewhere."""
    transport = httpx.HTTPTransport(local_address=source)
    headers = {"Authorization": f"Bearer {key}", "X-Forwarded-Proto": "https", "X-Forwarded-For": "10.1.2.3"}
    with httpx.Client(transport=transport) as client:
        return client.post(f"{base}/api/session", headers=headers)


def test_forwarded_https_is_believed_from_the_proxy_only(served: tuple[str, str]) -> None:
    base, key = served
    proxied = session_from("127.0.0.1", base, key)  # the proxy's address
    assert proxied.status_code == 200, proxied.text
    assert "secure" in proxied.headers["set-cookie"].lower()
    assert proxied.headers["strict-transport-security"] == "max-age=31536000; includeSubDomains"
    other = session_from("127.0.0.2", base, key)  # another machine, sending the same headers
    assert other.status_code == 200, other.text
    assert "secure" not in other.headers["set-cookie"].lower()
    assert "strict-transport-security" not in other.headers


@pytest.mark.parametrize(
    ("allowed", "words"), [("*", "would believe any client's forwarded headers"), ("proxy.lab", "is not an IP address")]
)
def test_a_proxy_list_that_trusts_everyone_or_names_no_address_is_refused(
    tmp_path: Path, allowed: str, words: str, capsys: pytest.CaptureFixture[str]
) -> None:
    url = f"sqlite:///{tmp_path / 'lab.db'}"
    assert main(["db", "--url", url, "upgrade"]) == 0
    assert main(["serve", "--url", url, "--archive", str(tmp_path / "a"), "--forwarded-allow-ips", allowed]) == 2
    assert words in capsys.readouterr().err
