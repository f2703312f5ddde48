"""The server's work process: calls run there and give back their result or their error, a kind's calls are
bounded (Busy beyond), a call whose client left stops at its next check, and the process ends with the server."""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from btfscan.service import offload
from btfscan.service.errors import Busy, Invalid
from btfscan.service.jobs import JobInvalid
from btfscan.service.offload import Cancelled, Offload


@pytest.fixture
def work() -> Iterator[Offload]:
    pool = Offload({"a": 1, "b": 2})
    yield pool
    pool.close()


def pid() -> int:
    return os.getpid()


def refuse(kind: str) -> None:
    if kind == "invalid":
        raise Invalid("n: too many", "n")
    if kind == "job":
        raise JobInvalid("rig", "nope", "the name of a configured rig")  # its constructor does not unpickle
    if kind == "odd":
        raise Odd(1, 2)
    raise KeyError("a bug")


class Odd(Exception):
    def __init__(self, a: int, b: int) -> None:
        super().__init__(f"{a} and {b}")


def until_cancelled(most_s: float) -> float:
    started = time.monotonic()
    while time.monotonic() - started < most_s:
        if offload.cancelled():
            raise Cancelled("stopped")
        time.sleep(0.01)
    return time.monotonic() - started


def counted() -> int:
    box = offload.kept("box", lambda: [0])
    box[0] += 1
    return box[0]


def test_a_call_runs_in_the_work_process_and_keeps_what_it_keeps(work: Offload) -> None:
    assert asyncio.run(work.run("a", pid)) != os.getpid()
    assert [asyncio.run(work.run("a", counted)) for _ in range(3)] == [1, 2, 3]  # one process, its cache kept
    assert work.busy("a") == 0


def test_errors_come_back_as_the_server_maps_them(work: Offload) -> None:
    with pytest.raises(Invalid, match="n: too many") as invalid:
        asyncio.run(work.run("a", refuse, "invalid"))
    assert invalid.value.field == "n"
    with pytest.raises(Invalid, match="rig: 'nope' is not allowed") as job:
        asyncio.run(work.run("a", refuse, "job"))
    assert job.value.field == "rig"
    with pytest.raises(KeyError, match="a bug"):
        asyncio.run(work.run("a", refuse, "bug"))
    with pytest.raises(RuntimeError, match="Odd: 1 and 2"):
        asyncio.run(work.run("a", refuse, "odd"))
    assert asyncio.run(work.run("a", pid)) != os.getpid()  # the process lives on


def test_beyond_a_kinds_limit_is_busy_and_other_kinds_go_on(work: Offload) -> None:
    async def main() -> None:
        first = asyncio.ensure_future(work.run("a", until_cancelled, 0.5))
        await asyncio.sleep(0.05)
        with pytest.raises(Busy, match="ask again"):
            await work.run("a", pid)
        assert await work.run("b", pid) != os.getpid()  # waits for the one process, is not refused
        assert await first >= 0.5

    asyncio.run(main())
    assert (work.busy("a"), work.busy("b")) == (0, 0)


def test_a_call_whose_client_left_stops_at_its_next_check_and_no_longer_counts() -> None:
    work = Offload({"a": 1}, workers=1)
    asked = []

    async def gone() -> bool:
        asked.append(time.monotonic())
        return len(asked) >= 2

    async def main() -> float:
        with pytest.raises(Cancelled):
            await work.run("a", until_cancelled, 30.0, gone=gone)
        assert work.busy("a") == 0  # given back at once: the next call of its kind is not refused
        started = time.monotonic()
        assert await work.run("a", until_cancelled, 0.05) >= 0.05  # its own flag: not stopped by the last one's
        return time.monotonic() - started

    try:
        assert asyncio.run(main()) < 5.0  # in the one work process, behind the first: which stopped, not ran 30 s
    finally:
        work.close()


def write(path: str) -> None:
    time.sleep(0.1)
    Path(path).write_text("ran", encoding="utf-8")


def test_a_client_that_leaves_while_its_call_is_handed_over_does_not_hold_its_place(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    work = Offload({"a": 1}, workers=1)
    handed = work._submit  # what _hand calls

    def slowly(*args: object) -> object:  # the first call starts the work process: seconds on a loaded machine
        time.sleep(1.5)
        return handed(*args)  # type: ignore[arg-type]

    monkeypatch.setattr(work, "_submit", slowly)

    async def left() -> bool:
        return True

    async def main() -> float:
        started = time.monotonic()
        with pytest.raises(Cancelled):
            await work.run("a", until_cancelled, 30.0, gone=left)
        return time.monotonic() - started

    try:
        assert asyncio.run(main()) < 1.0  # said at once, not after the 1.5 s hand-over
        assert work.busy("a") == 0  # and not counted: the next call of the kind is taken
        monkeypatch.setattr(work, "_submit", handed)
        started = time.monotonic()
        assert asyncio.run(work.run("a", until_cancelled, 0.05)) >= 0.05
        assert time.monotonic() - started < 10.0  # the first, handed over late, was told to stop: not its 30 s
    finally:
        work.close()


def test_a_call_whose_client_left_before_it_started_is_dropped(tmp_path: Path) -> None:
    work = Offload({"a": 4}, workers=1)  # one call runs, its queue holds two: the fourth waits in the server

    async def left() -> bool:
        return True

    async def main() -> None:
        first = asyncio.ensure_future(work.run("a", time.sleep, 2.0))  # no check: runs its 2 s
        queued = [asyncio.ensure_future(work.run("a", write, str(tmp_path / f"queued{i}"))) for i in range(2)]
        await asyncio.sleep(0.5)
        with pytest.raises(Cancelled):
            await work.run("a", write, str(tmp_path / "dropped"), gone=left)
        await asyncio.gather(first, *queued)

    try:
        asyncio.run(main())
        assert sorted(f.name for f in tmp_path.iterdir()) == ["queued0", "queued1"]  # the dropped one never ran
        assert work.busy("a") == 0
    finally:
        work.close()


def test_calls_that_do_not_stop_hold_their_flags_and_beyond_as_many_again_it_is_busy() -> None:
    work = Offload({"a": 1}, workers=1)  # one call of the kind at once, two flags

    async def left() -> bool:
        return True

    async def main() -> None:
        for _ in range(2):  # each given back at once, each still running (time.sleep does not check)
            with pytest.raises(Cancelled):
                await work.run("a", time.sleep, 1.5, gone=left)
        with pytest.raises(Busy, match="still stopping work whose clients left"):
            await work.run("a", time.sleep, 0.0)
        for _ in range(100):  # free again once they have ended
            await asyncio.sleep(0.1)
            with contextlib.suppress(Busy):
                await work.run("a", time.sleep, 0.0)
                return
        raise AssertionError("the flags were not given back when the calls ended")

    try:
        asyncio.run(main())
    finally:
        work.close()


def test_the_work_process_ends_with_the_server(tmp_path: Path) -> None:
    script = tmp_path / "server.py"  # a file, as the server's own script is: the work process imports it
    script.write_text(
        textwrap.dedent(
            """
            import asyncio, os, time
            from btfscan.service.offload import Offload
            if __name__ == "__main__":
                work = Offload()
                print(asyncio.run(work.run("sphere", os.getpid)), flush=True)
                time.sleep(60)
            """
        )
    )
    server = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        assert server.stdout is not None
        child = int(server.stdout.readline())
        os.kill(child, 0)  # running
        server.send_signal(signal.SIGKILL)
        server.wait(10)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and alive(child):
            time.sleep(0.1)
        assert not alive(child)
    finally:
        server.kill()
        server.wait(10)
        server.stdout.close()


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    status = Path(f"/proc/{pid}/stat")
    return not (status.exists() and status.read_text().split(") ")[-1].startswith("Z"))  # a zombie has ended
