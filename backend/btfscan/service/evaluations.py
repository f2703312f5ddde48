"""Evaluations of archived dense scans in the background: each strategy at each n, scored on the cylinder
(in-plane) or the sphere (hemisphere), as `btfscan evaluate` does.

Contract: `Evaluations.start` refuses a scan that is still running or not dense, sample counts it cannot
have, a second evaluation of one scan and more than `MAX_EVALUATIONS` at once (`Invalid`, `NotPossible`), then
scores on a thread of its own; `get` answers the running or failed evaluation with its progress or error, else
the stored `evaluation.json` (written whole once done), else None. A failure is kept until the next start.
The records are the API's bodies too (`EvaluationOut`, `ScoreOut`): what is stored is what is shown.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import threading
from collections.abc import Callable, Iterable, Iterator
from datetime import datetime
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, Field

from btfscan.dataset import Dataset, DatasetError, DenseScan
from btfscan.evaluation.report import evaluate
from btfscan.evaluation.sphere import DenseHemisphere, budgets, evaluate_hemisphere
from btfscan.hemisphere import HemispherePlan, Reach
from btfscan.plans import bind
from btfscan.reconstruction.methods import DEFAULT as DEFAULT_METHOD
from btfscan.reconstruction.methods import METHODS
from btfscan.sampling import STRATEGIES
from btfscan.service.background import Tasks, check_prior
from btfscan.service.errors import Invalid, NotPossible
from btfscan.store.archive import Archive
from btfscan.store.models import Scan, utcnow
from btfscan.store.states import SCAN_OPEN
from btfscan.store.storage import StorageUnavailable

log = logging.getLogger(__name__)

MAX_EVALUATIONS = 2  # running at once on one server: each keeps a core busy for seconds to minutes
NS = (10, 20, 30, 40)  # an in-plane evaluation's default sample counts


class ScoreOut(BaseModel):
    strategy: str
    n: int
    ssim: float = Field(description="the cylinder's SSIM (in-plane) or the sphere score (hemisphere)")
    flip: float | None
    unsampled: float | None = Field(None, description="hemisphere: mean 1 - SSIM of the dense images not sampled")
    per_light: list[float] | None = Field(None, description="hemisphere: the sphere score per light (0, 45, 70 deg)")
    samples: list[float] = Field(description="t of each sample (in-plane) or its position in the hemisphere plan")


class EvaluationOut(BaseModel):
    scan_id: int
    material: str
    state: Literal["running", "done", "failed"] = "done"
    score: Literal["cylinder", "sphere"] = "cylinder"
    method: str | None = Field(None, description="hemisphere: the reconstructor of the pairs not sampled")
    done: int = Field(0, description="(strategy, n) pairs scored so far")
    of: int = Field(0, description="(strategy, n) pairs to score")
    error: str | None = None
    scores: list[ScoreOut]
    created_at: datetime


def evaluation_file(archive: Archive, scan: Scan) -> Path:
    """Where a scan's finished evaluation is kept (on this machine: fetched from object storage if it is only
    there)."""
    key = f"{scan.folder}/evaluation.json"
    path = archive.resolve(key)
    if archive.remote and not path.is_file():
        with contextlib.suppress(FileNotFoundError, StorageUnavailable):  # none (or not now: the bucket is away)
            archive.local(key)
    return path


class Evaluations:
    """One server's evaluations: the running and failed ones by scan id, the finished ones in the archive."""

    def __init__(self) -> None:
        self.tasks = Tasks(EvaluationOut, "evaluation", "evaluated", MAX_EVALUATIONS)

    def start(
        self,
        archive: Archive,
        scan: Scan,
        strategies: list[str],
        ns: list[int] | None,
        with_flip: bool,
        method: str = DEFAULT_METHOD,
        reach: Reach | None = None,
    ) -> EvaluationOut:
        """Check the scan and the request, then score in the background; the evaluation as it starts. `reach`:
        what the scan's rig reaches, so a hemisphere scan complete over those pairs is evaluated over them."""
        if scan.status in SCAN_OPEN:
            raise NotPossible(f"scan {scan.id} is {scan.status}; evaluate it once it is complete")
        for st in strategies:
            if st not in STRATEGIES:
                raise Invalid(f"strategies: {st!r} is not one of {', '.join(sorted(STRATEGIES))}", "strategies")
        dataset = archive.dataset(scan, images=archive.remote)  # from the rows (images read in the background)
        plan = dataset.path
        if not isinstance(plan, HemispherePlan):
            try:
                plan = dataset.in_plane_path()
            except DatasetError as e:
                raise NotPossible(f"scan {scan.id} cannot be evaluated: {e}") from None
        what = "pairs of its hemisphere plan" if isinstance(plan, HemispherePlan) else "points of its path"
        if isinstance(plan, HemispherePlan) and reach is not None and len(dataset.samples) != len(plan.pairs):
            reached = bind(plan, reach)  # complete over the pairs its rig reaches: dense as far as it can be
            assert isinstance(reached, HemispherePlan)
            if len(dataset.samples) == len(reached.pairs):
                plan, what = reached, f"pairs of its plan that rig {scan.rig} reaches"
                dataset = dataclasses.replace(dataset, path=reached)
        size = len(plan.pairs) if isinstance(plan, HemispherePlan) else plan.grid.size
        if len(dataset.samples) != size:
            raise NotPossible(f"scan {scan.id} is not dense: it has {len(dataset.samples)} of the {size} {what}")
        # the defaults that fit: a 17-point path is evaluated at 10 samples, not refused for its 20, 30 and 40
        default = budgets(plan) if isinstance(plan, HemispherePlan) else [n for n in NS if n < size] or [size // 2]
        counts = sorted(set(ns if ns is not None else default))
        for n in counts:
            if not 2 <= n <= size:
                raise Invalid(f"ns: {n} is not between 2 and {size} (the points of the scan)", "ns")
        kind: Literal["cylinder", "sphere"] = "sphere" if isinstance(plan, HemispherePlan) else "cylinder"
        if method not in METHODS:
            raise Invalid(f"method: {method!r} is not one of {', '.join(METHODS)}", "method")
        if isinstance(plan, HemispherePlan):
            check_prior(plan, method)
        started = EvaluationOut(
            scan_id=scan.id,
            material=scan.material,
            state="running",
            score=kind,
            method=method if kind == "sphere" else None,
            done=0,
            of=len(strategies) * len(counts),
            scores=[],
            created_at=utcnow(),
        )
        self.tasks.claim(
            scan.id,
            started,
            lambda e: f"{e.done} of {started.of} done",
            lambda busy: (
                f"{len(busy)} evaluations are running (scans {', '.join(map(str, busy))}); start this one after them"
            ),
            evaluation_file(archive, scan),
        )
        threading.Thread(
            target=self._run,
            args=(
                archive,
                scan.id,
                dataset,
                evaluation_file(archive, scan),
                strategies,
                counts,
                with_flip,
                kind,
                method,
            ),
            daemon=True,
        ).start()
        return started

    def get(self, archive: Archive, scan: Scan) -> EvaluationOut | None:
        """The scan's evaluation: running (with its progress), failed (with the error), done, or None."""
        return self.tasks.get(scan.id, evaluation_file(archive, scan), "POST to run it again")

    def _run(
        self,
        archive: Archive,
        scan_id: int,
        dataset: Dataset,
        file: Path,
        strategies: list[str],
        ns: list[int],
        with_flip: bool,
        kind: Literal["cylinder", "sphere"],
        method: str,
    ) -> None:
        """The evaluation's work, on its own thread: progress in `current`, the result in the scan folder's
        evaluation.json (written whole), a failure kept with its message until the next start."""

        def counted(jobs: Iterable[tuple[str, int]]) -> Iterator[tuple[str, int]]:
            for k, job in enumerate(jobs):
                self.tasks.update(scan_id, done=k)
                yield job

        try:
            if kind == "sphere":
                scores = _sphere_scores(dataset, strategies, ns, counted, method)
            else:
                evaluation = evaluate(
                    DenseScan.from_dataset(dataset), strategies, ns, None, with_flip=with_flip, progress=counted
                )
                scores = [
                    ScoreOut(strategy=s.strategy, n=s.n, ssim=s.ssim, flip=s.flip, samples=list(s.samples))
                    for s in evaluation.scores
                ]
            out = self.tasks.ended(scan_id, state="done", done=len(scores), scores=scores)
            self.tasks.finish(scan_id, out, file)
            archive.publish(file.relative_to(archive.root).as_posix())  # kept in object storage too
        except Exception as e:  # reported on the evaluation, not lost on a thread: GET shows it
            log.exception("evaluation of scan %s failed", scan_id)
            self.tasks.fail(scan_id, e, dataset.root, file)


def _sphere_scores(
    dataset: Dataset,
    strategies: list[str],
    ns: list[int],
    progress: Callable[[Iterable[tuple[str, int]]], Iterable[tuple[str, int]]],
    method: str,
) -> list[ScoreOut]:
    result = evaluate_hemisphere(
        DenseHemisphere.from_dataset(dataset), strategies, ns, progress=progress, method=method
    )
    rows = result["scores"]
    assert isinstance(rows, list)
    return [
        ScoreOut(
            strategy=str(r["strategy"]),
            n=int(r["n"]),
            ssim=float(r["sphere"]),
            flip=None,
            unsampled=float(r["unsampled"]),
            per_light=[float(x) for x in r["per_light"]],
            samples=[float(k) for k in r["samples"]],
        )
        for r in rows
    ]
