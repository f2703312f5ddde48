"""The client verbs `submit`, `jobs`, `wait`, `download` and `import`: a running server, through its REST API.

They find the server in --server / $BTFSCAN_SERVER and the key in --key / $BTFSCAN_KEY.
"""

from __future__ import annotations

import argparse
import sys
import zipfile
from pathlib import Path
from typing import Any, TextIO

from btfscan.client import Client
from btfscan.hemisphere import DirectionSet
from btfscan.sampling import STRATEGIES
from btfscan.store.models import JobState


def _client(a: argparse.Namespace) -> Client:
    return Client(a.server, a.key)


def cmd_submit(a: argparse.Namespace) -> None:
    plan: dict[str, object] = {"kind": "in-plane", "start": a.start, "stop": a.stop, "resolution": a.resolution}
    plan["light_offset"] = a.light_offset
    if a.plan or a.lights or a.views:  # a hemisphere: the sets as the API spells them (rings as an object)
        lights = a.lights or a.plan or a.views
        views = a.views or a.plan or lights
        plan = {
            "kind": "hemisphere",
            "lights": DirectionSet.from_spec(lights, "--lights").to_json(),
            "views": DirectionSet.from_spec(views, "--views").to_json(),
        }
    body = {"rig": a.rig, "material": a.material, "n": a.n, "strategy": a.strategy, "plan": plan}
    body |= {"notes": a.notes, "tags": a.tag, "priority": a.priority}
    if a.until is not None:
        body["until"] = a.until
    with _client(a) as c:
        job = c.submit(**body)
        eta = f"about {job['eta_s']:.0f} s"
        said = f"job {job['id']} is {job['state']} on rig {job['rig']} ({eta}); it writes scan {job['scan_id']}"
        print(job["id"] if a.quiet else said)  # -q: the number alone, for a script's job=$(btfscan submit -q ...)
        if a.wait:
            _wait(c, job["id"], sys.stderr if a.quiet else sys.stdout)


def cmd_jobs(a: argparse.Namespace) -> None:
    with _client(a) as c:
        listed = list(reversed(c.jobs(a.rig, a.state, a.limit)))
        if listed:
            print(f"{'job':>5}  {'scan':>5}  {'state':<9}  {'rig':<8}  {'done':>7}  material")
        for j in listed:
            eta = f", ~{j['eta_s']:.0f} s left" if j["eta_s"] else ""
            scan = "-" if j["scan_id"] is None else str(j["scan_id"])
            done = f"{j['done']:>3}/{j['n']:<3}"
            print(f"{j['id']:5d}  {scan:>5}  {j['state']:<9}  {j['rig']:<8}  {done:>7}  {j['material']}{eta}")


def _wait(c: Client, job_id: int, out: TextIO = sys.stdout) -> None:
    from tqdm import tqdm

    job = c.job(job_id)
    bar = tqdm(total=job["n"], initial=job["done"], desc=f"job {job_id}", unit="sample", file=sys.stderr)
    final = job
    for event in c.events(job_id):
        if event["kind"] == "sample":
            bar.n = event["done"]
            bar.set_postfix_str(f"eta {event['eta_s']:.0f} s")
            bar.refresh()
        elif event["kind"] == "job" and "estimate" in event:
            e = event["estimate"]
            wait = "" if e.get("views_measured", True) else " (not before every view has a sample)"
            bar.set_postfix_str(f"estimate {e['sphere']:.3f} of {event['until']:g}{wait}")
            bar.refresh()
        elif event["kind"] == "job":
            final = event
    bar.close()
    state = final.get("state")
    error = f": {final['error']}" if final.get("error") else ""
    scan = job["scan_id"] if job["scan_id"] is not None else c.job(job_id)["scan_id"]  # the last word: its scan
    print(f"job {job_id} {state}{error}; scan {scan}", file=out)
    if state != "completed":
        raise SystemExit(1)


def cmd_wait(a: argparse.Namespace) -> None:
    with _client(a) as c:
        _wait(c, a.job)


def cmd_download(a: argparse.Namespace) -> None:
    if (a.scan is None) == (a.job is None):
        raise ValueError("download: give a scan id, or --job N for the scan job N wrote (not both)")
    with _client(a) as c:
        scan_id = a.scan
        if a.job is not None:
            scan_id = c.job(a.job)["scan_id"]
            if scan_id is None:
                raise ValueError(f"download: job {a.job} has no scan yet (it was queued before scans were reserved)")
        scan = c.scan(scan_id)
        folder = c.download(scan_id, a.out)
    job = f"job {scan['job_id']}" if scan["job_id"] is not None else "imported"
    said = f"scan {scan_id} ({job}, {scan['material']}, {scan['status']}) is in {folder} (checksums verified)"
    print(folder if a.quiet else said)


def cmd_import(a: argparse.Namespace) -> None:
    if not a.path.exists():
        raise ValueError(f"import: {a.path} does not exist (give a dataset folder or zip, or a Bonn zip)")
    if not a.path.is_dir() and not zipfile.is_zipfile(a.path):
        raise ValueError(f"import: {a.path} is neither a folder nor a zip")
    with _client(a) as c:
        scan = c.import_scan(a.path, a.material, a.notes, a.tag)
    said = f"{a.path} is scan {scan['id']} ({scan['material']}, {scan['samples']} samples, {scan['status']})"
    print(scan["id"] if a.quiet else said)


def add_commands(sub: Any) -> None:
    def client_args(p: argparse.ArgumentParser) -> None:
        p.add_argument("--server", help="server address (default: $BTFSCAN_SERVER, else http://127.0.0.1:8000)")
        p.add_argument("--key", help="API key (default: $BTFSCAN_KEY)")

    s = sub.add_parser("submit", help="queue a scan job on the server")
    client_args(s)
    s.add_argument("--rig", default="sim", help="the rig's name (default sim; `GET /api/rigs` lists them)")
    s.add_argument(
        "--material",
        required=True,
        help="what is on the rig: a name, or on a simulated rig green-resin, ..., random:SEED",
    )
    s.add_argument("-n", type=int, default=30, help="samples (with --until: at most)")
    s.add_argument(
        "--strategy",
        default="adaptive",
        choices=sorted(STRATEGIES),
        help="where to sample next (default adaptive; paper: the paper's mean-luminance rule)",
    )
    s.add_argument(
        "--until",
        type=float,
        metavar="SCORE",
        help="a hemisphere scan: stop when its estimated sphere score reaches SCORE (e.g. 0.98), n the ceiling",
    )
    s.add_argument("--start", type=float, default=-79.0, help="the path's first view angle t (deg, default -79)")
    s.add_argument("--stop", type=float, default=79.0, help="its last (deg, default 79)")
    s.add_argument("--resolution", type=float, default=1.0, help="its grid step (deg, default 1)")
    s.add_argument("--light-offset", type=float, default=-10.0, help="light angle minus view angle (deg, default -10)")
    sets = "ubo81 or rings:THETA_STEP,THETA_MAX"
    s.add_argument("--plan", help=f"a hemisphere scan instead of the path: every pair of the set ({sets})")
    s.add_argument("--lights", help="the hemisphere's light directions (default: --plan's set)")
    s.add_argument("--views", help="the hemisphere's view directions (default: --plan's set)")
    s.add_argument("--notes", default="", help="notes kept with the scan")
    s.add_argument("--tag", action="append", default=[], help="a tag for the scan (again for more)")
    s.add_argument("--priority", type=int, default=0, help="higher runs first (default 0; FIFO within a priority)")
    s.add_argument("--wait", action="store_true", help="show progress until the job ends")
    s.add_argument(
        "-q", "--quiet", action="store_true", help="print the job's number alone (job=$(btfscan submit -q ...))"
    )
    s.set_defaults(func=cmd_submit)

    j = sub.add_parser("jobs", help="list the server's jobs")
    client_args(j)
    j.add_argument("--rig", help="only this rig's")
    j.add_argument(
        "--state", action="append", choices=[s.value for s in JobState], help="only jobs in this state (again for more)"
    )
    j.add_argument("--limit", type=int, default=50, help="at most this many, newest first (default 50)")
    j.set_defaults(func=cmd_jobs)

    w = sub.add_parser("wait", help="follow a job to its end with a progress bar")
    client_args(w)
    w.add_argument("job", type=int, help="the job's id (what `submit` prints as job)")
    w.set_defaults(func=cmd_wait)

    d = sub.add_parser("download", help="download an archived scan as a dataset folder")
    client_args(d)
    d.add_argument("scan", type=int, nargs="?", help="the scan's id (what `submit` and `jobs` print as scan)")
    d.add_argument("--job", type=int, help="instead of a scan id: the scan job N wrote")
    d.add_argument("--out", type=Path, default=Path("."), help="the folder to put the scan's folder in (default .)")
    d.add_argument("-q", "--quiet", action="store_true", help="print the scan's folder alone")
    d.set_defaults(func=cmd_download)

    i = sub.add_parser("import", help="add a dataset folder or zip (or a Bonn database) to the server's archive")
    client_args(i)
    i.add_argument("path", type=Path, help="a dataset folder or its zip (as download gives), or a Bonn zip or folder")
    i.add_argument("--material", help="the material's name (default: the manifest's, or the Bonn zip's name)")
    i.add_argument("--notes", default="", help="notes kept with the scan")
    i.add_argument("--tag", action="append", default=[], help="a tag for the scan (again for more)")
    i.add_argument("-q", "--quiet", action="store_true", help="print the new scan's number alone")
    i.set_defaults(func=cmd_import)
