"""What the long commands cost, for the docs: `btfscan evaluate --n 5:60` of the paper's dense scan, a Bonn
export of a 328-sample hemisphere scan (full floats, half floats, JPEG), and a scan's first sphere preview
(what the server renders on the first request of a scan's page; later ones come from its cache).

Prints numbers (bench/results/durations.txt); nothing asserted. Each is run as a lab runs it: the commands
as processes of their own, the export through the library the server calls.

.venv/bin/python bench/durations.py [--size 512] [--hemisphere-sizes 64,256] [--sphere-sizes 64,256]
"""

from __future__ import annotations

import argparse
import io
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

from btfscan.dataset import load_dataset, write_dataset
from btfscan.hemisphere import HemispherePlan
from btfscan.materials import Material
from btfscan.ubo import IMAGE_KINDS, export_ubo
from reconstruction import uniform  # bench/reconstruction.py: the same 328 pairs it reconstructs
from record import recorded  # bench/record.py: the script's own folder is on sys.path
from server import bench_server  # bench/server.py: a real server on a scratch database

BTFSCAN = Path(sys.executable).with_name("btfscan")


def run(*args: str) -> tuple[float, str]:
    """A btfscan command's wall time and what it printed on stderr (its progress, away from a terminal)."""
    start = time.perf_counter()
    done = subprocess.run([str(BTFSCAN), *args], check=True, capture_output=True, text=True)
    return time.perf_counter() - start, done.stderr


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--material", default="black-velvet")
    p.add_argument("--size", type=int, default=512, help="the dense in-plane scan's images (simulate's default)")
    p.add_argument("--hemisphere-sizes", default="64,256", help="the 328-sample scan's image sizes to export")
    p.add_argument("--sphere-sizes", default="64,256", help="the hemisphere scans previewed, their image sizes")
    a = p.parse_args()
    with recorded("durations"), tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        dense = work / "dense"
        took, _ = run("simulate", a.material, str(dense), "--size", str(a.size))
        print(f"simulate {a.material} --size {a.size} (the paper's 159 images): {took:.0f} s")
        took, said = run("evaluate", str(dense), "--n", "5:60", "--out", str(work / "evaluated"))
        lines = [line for line in said.splitlines() if line.strip()]
        print(f"evaluate --n 5:60 of it (every strategy, SSIM and FLIP): {took / 60:.1f} min, {len(lines)} lines said")

        plan = HemispherePlan.of("ubo81")
        chosen = uniform(plan, 328)
        for size in (int(s) for s in a.hemisphere_sizes.split(",")):
            m = Material("random:1000", size)
            scan = work / f"hemisphere{size}"
            write_dataset(scan, "random:1000", [(*plan.pairs[k], m.render(*plan.pairs[k])) for k in chosen], plan)
            dataset = load_dataset(scan)
            sizes = []
            for kind in IMAGE_KINDS:
                out = io.BytesIO()
                start = time.perf_counter()
                export_ubo(dataset, out, kind)
                sizes.append(f"{kind} {out.tell() / 2**20:.1f} MB in {time.perf_counter() - start:.1f} s")
            print(f"Bonn export of 328 samples at {size} px: " + ", ".join(sizes))

        # the scan's page on a real server: the first sphere (its work process started, the samples read, the
        # reconstructor chosen by cross-validation), the same again (from the cache), then another light
        for size in (int(s) for s in a.sphere_sizes.split(",")):
            scan = work / f"hemisphere{size}"
            if not scan.exists():
                m = Material("random:1000", size)
                write_dataset(scan, "random:1000", [(*plan.pairs[k], m.render(*plan.pairs[k])) for k in chosen], plan)
            previews(scan, size)


def previews(scan: Path, size: int) -> None:
    """The sphere previews of the dataset `scan`, imported into a fresh server: their times, printed."""
    with bench_server("sqlite", 0) as (base, key):
        env = {"BTFSCAN_SERVER": base, "BTFSCAN_KEY": key}
        scan_id = subprocess.run(
            [str(BTFSCAN), "import", str(scan), "-q"], check=True, capture_output=True, text=True, env=env
        ).stdout.strip()
        for what, light in (("first", "45,0"), ("the same again", "45,0"), ("another light", "70,0")):
            start = time.perf_counter()
            auth = {"Authorization": f"Bearer {key}"}
            url = f"{base}/api/scans/{scan_id}/sphere.png"
            httpx.get(url, params={"light": light}, headers=auth, timeout=600).raise_for_status()
            took = time.perf_counter() - start
            print(f"sphere preview, 328 samples of {size} px, on the server: {what} ({light}) {took:.1f} s")


if __name__ == "__main__":
    main()
