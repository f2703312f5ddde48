"""Benchmarks of the lab server; prints numbers, kept in bench/results/server.txt (the docs:
results/benchmarks.md). Not a test: nothing is asserted.

.venv/bin/python bench/server.py [--only pipeline|archive|watchers] [--postgres URL]

- pipeline: software overhead per sample of the worker (HDR merge, sampler, EXR write, DB commit, event) on the
  simulated rig at time_scale 0, 512x512; the simulator's rendering is the camera's time, not overhead.
- archive: listing and filtering 10,000 scans / 300,000 samples through the REST API, SQLite and PostgreSQL.
- plans: long plans (a 6,561-pair hemisphere, explicit lists of 5,000 and 6,561 pairs): submit, estimate, job GET,
  and the worker's per-sample read of its job.
- watchers: 100 WebSocket clients watching one running job on a real server; delivery and delay.
- load: a real server running a hemisphere scan while anonymous-looking clients ask for sphere previews of it
  (4 loops of 1024 px, each a new light) or estimates of 10,000-pair plans (4 loops): the worker's sample
  interval and /api/health's latency in each phase, beside a quiet phase.
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import json
import os
import random
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import insert
from sqlalchemy.orm import Session, sessionmaker

from btfscan.geometry import InPlanePath
from btfscan.materials import Material
from btfscan.rig.camera import DEFAULT_EXPOSURES, VirtualCamera, merge_hdr
from btfscan.rig.kinematics import Kinematics
from btfscan.rig.rig import Rig
from btfscan.rig.stage import SimulatedStage
from btfscan.service.jobs import JobRequest, claim, submit
from btfscan.service.run import run_job
from btfscan.store.archive import Archive
from btfscan.store.db import make_engine, scratch_postgres, upgrade
from btfscan.store.keys import create_key
from btfscan.store.models import RigRow, Role, Sample, Scan
from record import recorded  # bench/record.py: the script's own folder is on sys.path

PG = os.environ.get("BTFSCAN_TEST_POSTGRES", "postgresql+psycopg://postgres@127.0.0.1:5432/test")
EXE = str(Path(sys.executable).parent / "btfscan")


def pct(xs: list[float], q: float) -> float:
    return float(np.percentile(np.array(xs), q))


def line(label: str, xs: list[float]) -> str:
    ms = [1000 * x for x in xs]
    return f"  {label:34s} p50 {pct(ms, 50):7.2f} ms   p95 {pct(ms, 95):7.2f} ms   max {max(ms):7.2f} ms"


@contextmanager
def database(kind: str, folder: Path) -> Iterator[str]:
    if kind == "sqlite":
        yield f"sqlite:///{folder / f'bench-{uuid.uuid4().hex[:6]}.db'}"
        return
    with scratch_postgres(PG, "btfscan_bench") as url:
        yield url


def bench_pipeline(kinds: list[str], size: int = 512, n: int = 30) -> None:
    print(f"pipeline overhead per sample, simulated rig at time_scale 0, {size}x{size}, n = {n}:")
    kin = Kinematics()
    frames_stage = SimulatedStage(time_scale=0)
    camera = VirtualCamera(Material("green-resin", size), frames_stage, kin)

    async def frames() -> list[Any]:
        return [await camera.capture(e) for e in DEFAULT_EXPOSURES]

    raw = asyncio.run(frames())
    image = merge_hdr(raw)
    merges, writes = [], []
    with tempfile.TemporaryDirectory() as tmp:
        archive = Archive(Path(tmp))
        for i in range(10):
            t0 = time.perf_counter()
            merge_hdr(raw)
            merges.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            archive.write_image("s", i, image)
            writes.append(time.perf_counter() - t0)
    merge, write = statistics.median(merges), statistics.median(writes)
    print(f"  HDR merge of 5 frames (in the capture)     median {1000 * merge:6.1f} ms")
    print(f"  EXR write + fsync + SHA-256 (in a thread)  median {1000 * write:6.1f} ms")
    for kind in kinds:
        with tempfile.TemporaryDirectory() as tmp, database(kind, Path(tmp)) as url:
            upgrade(url)
            engine = make_engine(url)
            sessions = sessionmaker(engine, expire_on_commit=False)
            with sessions() as s:
                s.add(RigRow(name="sim", config={}))
                s.commit()
                plan = InPlanePath().to_json()
                job = submit(s, JobRequest("sim", plan, "adaptive", n, "green-resin"), kin)
                claim(s, "sim")
            stage = SimulatedStage(time_scale=0)
            rig = Rig("sim", stage, VirtualCamera(Material("green-resin", size), stage, kin), kin)
            spans: list[tuple[float, float]] = []
            real = rig.measure

            async def timed_measure(light: Any, view: Any, real: Any = real, spans: Any = spans) -> Any:
                t0 = time.perf_counter()
                m = await real(light, view)
                spans.append((t0, time.perf_counter()))
                return m

            rig.measure = timed_measure  # type: ignore[method-assign]
            asyncio.run(rig.measure(*InPlanePath().directions(0.0)))  # the material's maps, outside the timing
            spans.clear()
            t0 = time.perf_counter()
            asyncio.run(run_job(sessions, rig, Archive(Path(tmp) / "archive"), job.id))
            total = time.perf_counter() - t0
            engine.dispose()
        gaps = [b[0] - a[1] for a, b in itertools.pairwise(spans)]
        measure = statistics.mean(e - s for s, e in spans)
        print(
            f"  {kind:10s} per sample {1000 * total / n:6.1f} ms: rig.measure {1000 * measure:6.1f} ms, between "
            f"samples median {1000 * statistics.median(gaps):5.1f} ms (p95 {pct([1000 * g for g in gaps], 95):5.1f});"
            f" overhead on the critical path (merge + between) {1000 * (merge + statistics.median(gaps)):5.1f} ms"
        )


def populate(url: str, scans: int = 10_000, per_scan: int = 30) -> None:
    upgrade(url)
    engine = make_engine(url)
    rng = random.Random(1)
    materials = [f"material-{i:03d}" for i in range(200)]
    tags = ["glossy", "matte", "fabric", "metal", "resin", "calibration", "demo", "dense"]
    start = datetime(2026, 1, 1, tzinfo=UTC)
    with Session(engine) as s:
        s.add_all([RigRow(name=f"rig{i}", config={}) for i in range(4)])
        s.commit()
        rows = [
            {
                "rig": f"rig{i % 4}",
                "material": rng.choice(materials),
                "notes": f"batch {i // 100}, sample holder {rng.randint(1, 40)}",
                "tags": rng.sample(tags, 2),
                "search": "",  # filled below as the model would (a bulk insert skips the ORM's events)
                "operator": "bench",
                "plan": InPlanePath().to_json(),
                "strategy": "adaptive",
                "n": per_scan,
                "status": rng.choice(["completed"] * 8 + ["failed", "cancelled"]),
                "folder": f"scans/{i + 1:06d}",
                "created_at": start + timedelta(minutes=i),
            }
            for i in range(scans)
        ]
        for r in rows:
            r["search"] = " ".join([r["material"], r["notes"], *r["tags"]]).lower()
        for k in range(0, scans, 2000):
            s.execute(insert(Scan), rows[k : k + 2000])
        s.commit()
        samples = [
            {
                "scan_id": scan,
                "order": o,
                "theta_l": 20.0,
                "phi_l": 0.0,
                "theta_v": 10.0,
                "phi_v": 0.0,
                "axes": {},
                "exposures": [],
                "mean_luminance": 0.1,
                "image": f"images/{o:05d}.exr",
                "sha256": "0" * 64,
                "captured_at": start,
            }
            for scan in range(1, scans + 1)
            for o in range(per_scan)
        ]
        for k in range(0, len(samples), 10_000):
            s.execute(insert(Sample), samples[k : k + 10_000])
        s.commit()
    engine.dispose()


def bench_archive(kinds: list[str], repeat: int = 40) -> None:
    from fastapi.testclient import TestClient

    from btfscan.api.app import create_app
    from btfscan.api.settings import Settings

    print(f"archive listing through the REST API (10,000 scans, 300,000 samples; {repeat} requests each):")
    queries = {
        "newest page (50)": "",
        "material filter": "material=material-042",
        "tag filter": "tag=calibration",
        "text search": "q=holder 17",
        "rig + status": "rig=rig2&status=failed",
        "date range": "since=2026-01-02T00:00:00Z&until=2026-01-03T00:00:00Z",
        "sort by material": "sort=material",
        "deep page (offset 9000)": "offset=9000",
    }
    for kind in kinds:
        with tempfile.TemporaryDirectory() as tmp, database(kind, Path(tmp)) as url:
            t0 = time.perf_counter()
            populate(url)
            print(f" {kind} (filled in {time.perf_counter() - t0:.0f} s):")
            engine = make_engine(url)
            with Session(engine) as s:
                key = create_key(s, "bench", Role.viewer)[1]
            engine.dispose()
            # the rows have no image files: the start-up reconciliation would mark every scan damaged
            settings = Settings(database_url=url, archive=Path(tmp) / "archive", workers=False, reconcile=False)
            with TestClient(create_app(settings)) as client:
                headers = {"Authorization": f"Bearer {key}"}
                for label, q in queries.items():
                    xs = []
                    for _ in range(repeat):
                        t0 = time.perf_counter()
                        r = client.get(f"/api/scans?{q}", headers=headers)
                        xs.append(time.perf_counter() - t0)
                        assert r.status_code == 200, r.text
                    print(line(f"{label} ({r.json()['total']} match)", xs))


def bench_plans(kinds: list[str], repeat: int = 10) -> None:
    """Long plans through the REST API: submitting, estimating and reading a job, and the worker's per-sample
    read of its job (the state only, not the plan)."""
    from fastapi.testclient import TestClient
    from sqlalchemy import select

    from btfscan.api.app import create_app
    from btfscan.api.settings import Settings
    from btfscan.store.models import Job

    rng = random.Random(3)
    directions = [
        {
            "light": {"theta": rng.uniform(20, 80), "phi": rng.uniform(0, 360)},
            "view": {"theta": rng.uniform(0, 15), "phi": rng.uniform(0, 360)},
        }
        for _ in range(6_561)
    ]
    plans = {
        "hemisphere ubo81 x ubo81 (6,561 pairs)": {"kind": "hemisphere", "lights": "ubo81", "views": "ubo81"},
        "explicit list, 5,000 pairs": {"kind": "directions", "directions": directions[:5_000]},
        "explicit list, 6,561 pairs": {"kind": "directions", "directions": directions},
    }
    print(f"long plans through the REST API (median and max of {repeat}):")
    for kind in kinds:
        with tempfile.TemporaryDirectory() as tmp, database(kind, Path(tmp)) as url:
            upgrade(url)
            engine = make_engine(url)
            with Session(engine) as s:
                key = create_key(s, "bench", Role.operator)[1]
            settings = Settings(database_url=url, archive=Path(tmp) / "archive", workers=False)
            print(f" {kind}:")
            with TestClient(create_app(settings)) as client:
                headers = {"Authorization": f"Bearer {key}"}
                for label, plan in plans.items():
                    body = {"rig": "sim", "plan": plan, "strategy": "adaptive", "n": 300, "material": "m"}
                    timings: dict[str, list[float]] = {"estimate": [], "submit": [], "job GET": [], "worker": []}
                    for _ in range(repeat):
                        t0 = time.perf_counter()
                        r = client.post("/api/jobs/estimate", json=body, headers=headers)
                        timings["estimate"].append(time.perf_counter() - t0)
                        assert r.status_code == 200, r.text
                        t0 = time.perf_counter()
                        r = client.post("/api/jobs", json=body, headers=headers)
                        timings["submit"].append(time.perf_counter() - t0)
                        assert r.status_code == 201, r.text
                        job_id = r.json()["id"]
                        t0 = time.perf_counter()
                        r = client.get(f"/api/jobs/{job_id}", headers=headers)
                        timings["job GET"].append(time.perf_counter() - t0)
                        assert r.status_code == 200, r.text
                        with Session(engine) as s:  # what the worker does before each sample
                            job = s.scalars(select(Job).where(Job.id == job_id)).one()
                            t0 = time.perf_counter()
                            s.refresh(job, ["state"])
                            timings["worker"].append(time.perf_counter() - t0)
                    print(f"  {label}:")
                    for what, xs in timings.items():
                        name = "worker's per-sample job read" if what == "worker" else what
                        median, top = statistics.median(xs) * 1e3, max(xs) * 1e3
                        print(f"    {name:30} median {median:7.1f} ms   max {top:7.1f} ms")
            engine.dispose()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def bench_server(kind: str, time_scale: float) -> Iterator[tuple[str, str]]:
    """`btfscan serve` on a free port over a scratch database of `kind`, with one simulated rig `sim` (64 px at
    `time_scale`), until it answers; (its address, an operator key). Stopped with SIGINT afterwards."""
    import httpx

    with tempfile.TemporaryDirectory() as tmp, database(kind, Path(tmp)) as url:
        upgrade(url)
        engine = make_engine(url)
        with Session(engine) as s:
            key = create_key(s, "bench", Role.operator)[1]
        engine.dispose()
        config = Path(tmp) / "rigs.toml"
        config.write_text(
            '[[rig]]\nname = "sim"\nexposures_ms = [0.25, 1, 4]\n[rig.stage]\nkind = "simulated"\n'
            f'time_scale = {time_scale}\n[rig.camera]\nkind = "virtual"\nmaterial = "green-resin"\nsize = 64\n',
            encoding="utf-8",
        )
        port = free_port()
        base = f"http://127.0.0.1:{port}"
        cmd = [EXE, "serve", "--port", str(port), "--url", url, "--archive", f"{tmp}/archive"]
        server = subprocess.Popen([*cmd, "--config", str(config), "--log-level", "warning"])
        try:
            deadline = time.monotonic() + 60
            while True:
                try:
                    if httpx.get(f"{base}/api/health").is_success:
                        break
                except httpx.HTTPError:
                    time.sleep(0.1)
                if time.monotonic() > deadline:
                    raise RuntimeError("server did not start")
            yield base, key
        finally:
            server.send_signal(signal.SIGINT)
            server.wait(60)


def bench_watchers(kinds: list[str], watchers: int = 100, n: int = 40) -> None:

    print(f"{watchers} WebSocket watchers of one running job (n = {n}, 64 px, time_scale 0.02), real server:")
    for kind in kinds:
        with bench_server(kind, 0.02) as (base, key):
            headers = {"Authorization": f"Bearer {key}"}
            plan = InPlanePath().to_json()
            body = {"rig": "sim", "plan": plan, "n": n, "material": "green-resin", "strategy": "adaptive"}
            delays, counts = asyncio.run(_watch(base, key, headers, body, watchers))
        complete = sum(1 for c in counts if c == n)
        print(
            f"  {kind:10s} {complete}/{watchers} watchers got all {n} sample events; delay from commit to client: "
            f"p50 {pct(delays, 50):6.1f} ms   p95 {pct(delays, 95):6.1f} ms   max {max(delays):6.1f} ms"
        )


async def _watch(
    base: str, key: str, headers: dict[str, str], body: dict[str, Any], watchers: int
) -> tuple[list[float], list[int]]:
    import httpx
    import websockets

    ws_base = base.replace("http", "ws")
    async with httpx.AsyncClient(base_url=base, headers=headers) as http:
        blocker = (await http.post("/api/jobs", json={**body, "n": 1})).json()["id"]  # rig busy while we connect
        job = (await http.post("/api/jobs", json=body)).json()["id"]
        del blocker
        delays: list[float] = []
        counts: list[int] = []
        ready = asyncio.Event()
        connected = [0]

        async def watcher() -> None:
            got = 0
            async with websockets.connect(f"{ws_base}/api/events?job={job}&key={key}", max_queue=None) as ws:
                connected[0] += 1
                if connected[0] == watchers:
                    ready.set()
                async for raw in ws:
                    now = datetime.now(UTC)
                    m = json.loads(raw)
                    if m.get("kind") == "sample":
                        got += 1
                        delays.append((now - datetime.fromisoformat(m["at"])).total_seconds() * 1000)
                    if m.get("kind") == "job" and m.get("state") in ("completed", "failed", "cancelled"):
                        break
            counts.append(got)

        tasks = [asyncio.create_task(watcher()) for _ in range(watchers)]
        await asyncio.wait_for(asyncio.gather(*tasks), 600)
        return delays, counts


def bench_load(kinds: list[str], phase_s: float = 20.0, loops: int = 4) -> None:
    import httpx

    from btfscan.hemisphere import HemispherePlan

    print(f"a running hemisphere scan under load (ubo81 x rings:30,60, 64 px, time_scale 0.1; {phase_s:g} s a phase):")
    pairs = list(HemispherePlan.of("ubo81", "rings:10,80").on_rig(Kinematics()).pairs)  # 15,180 distinct
    directions = [
        {"light": {"theta": a.theta, "phi": a.phi}, "view": {"theta": b.theta, "phi": b.phi}} for a, b in pairs
    ][:10_000]
    with bench_server("sqlite", 0.1) as (base, key):
        headers = {"Authorization": f"Bearer {key}"}
        rings = {"theta_step": 30.0, "theta_max": 60.0}
        body = {"rig": "sim", "plan": {"kind": "hemisphere", "lights": "ubo81", "views": rings}, "n": 1000}
        body |= {"material": "green-resin", "strategy": "uniform"}
        job = httpx.post(f"{base}/api/jobs", json=body, headers=headers).json()
        while httpx.get(f"{base}/api/jobs/{job['id']}", headers=headers).json()["done"] < 20:
            time.sleep(0.2)
        estimate = {"rig": "sim", "plan": {"kind": "directions", "directions": directions}, "n": 30}
        estimate |= {"material": "x"}
        phases: dict[str, Callable[[httpx.Client, random.Random], int] | None] = {
            "quiet": None,
            f"{loops} loops of sphere.png?size=1024": lambda c, rng: (
                c.get(
                    f"/api/scans/{job['scan_id']}/sphere.png",
                    params={"size": 1024, "light": f"{rng.uniform(0, 80):.2f},{rng.uniform(0, 360):.2f}"},
                ).status_code
            ),
            f"{loops} loops of 10,000-pair estimates": lambda c, _: (
                c.post("/api/jobs/estimate", json=estimate).status_code
            ),
        }
        for name, request in phases.items():
            intervals, health, statuses = _load_phase(base, headers, job["id"], request, loops, phase_s)
            answered = ", ".join(f"{n} x {code}" for code, n in sorted(statuses.items())) or "-"
            print(
                f"  {name:36s} sample interval median {1000 * statistics.median(intervals):6.0f} ms "
                f"({len(intervals)} samples); /api/health p50 {pct(health, 50):6.1f} ms  p95 "
                f"{pct(health, 95):6.1f} ms  max {max(health):7.1f} ms; requests: {answered}"
            )


def _load_phase(
    base: str,
    headers: dict[str, str],
    job_id: int,
    request: Callable[[Any, random.Random], int] | None,
    loops: int,
    seconds: float,
) -> tuple[list[float], list[float], dict[int, int]]:
    """The job's sample intervals and /api/health's latencies (ms) while `loops` threads send `request`."""
    import threading

    import httpx

    stop = threading.Event()
    statuses: dict[int, int] = {}

    def loop(k: int) -> None:
        rng = random.Random(k)
        with httpx.Client(base_url=base, headers=headers, timeout=120) as c:
            while not stop.is_set():
                code = request(c, rng) if request is not None else 0
                statuses[code] = statuses.get(code, 0) + 1

    threads = [threading.Thread(target=loop, args=(k,)) for k in range(loops if request is not None else 0)]
    started = datetime.now(UTC)
    for t in threads:
        t.start()
    health = []
    end = time.monotonic() + seconds
    with httpx.Client(base_url=base, timeout=60) as c:
        while time.monotonic() < end:
            t0 = time.perf_counter()
            c.get("/api/health")
            health.append(1000 * (time.perf_counter() - t0))
            time.sleep(0.1)
    finished = datetime.now(UTC)
    stop.set()
    for t in threads:
        t.join()
    events = httpx.get(f"{base}/api/jobs/{job_id}/events", params={"samples": "true"}, headers=headers).json()
    times = sorted(datetime.fromisoformat(e["at"]) for e in events if e["kind"] == "sample")
    inside = [t for t in times if started <= t <= finished]
    intervals = [(b - a).total_seconds() for a, b in itertools.pairwise(inside)] or [float("nan")]
    return intervals, health, statuses


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--only", choices=["pipeline", "archive", "plans", "watchers", "load"])
    p.add_argument("--sqlite-only", action="store_true")
    a = p.parse_args()
    kinds = ["sqlite"] if a.sqlite_only else ["sqlite", "postgresql"]
    benches: dict[str, Callable[[list[str]], None]] = {
        "pipeline": bench_pipeline,
        "archive": bench_archive,
        "plans": bench_plans,
        "watchers": bench_watchers,
        "load": bench_load,
    }
    with recorded(f"server-{a.only}" if a.only else "server"):
        for name, bench in benches.items():
            if a.only in (None, name):
                bench(kinds)


if __name__ == "__main__":
    main()
