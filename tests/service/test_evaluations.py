"""Evaluations of archived dense scans in the background: what is refused before a thread starts, the progress
and the scores kept, a failure kept with its reason, and the stored result read back by another server."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Any

import pytest

import btfscan.service.evaluations as evaluations_module
from btfscan.evaluation import report
from btfscan.hemisphere import HemispherePlan
from btfscan.rig.kinematics import Kinematics
from btfscan.service.errors import Invalid, NotPossible
from btfscan.service.evaluations import MAX_EVALUATIONS, EvaluationOut, Evaluations, evaluation_file
from btfscan.store.archive import Archive
from btfscan.store.models import Scan
from tests.service.archived import PATH, in_plane, scan_of

EVERY_T = [PATH.axis.value(k) for k in range(PATH.grid.size)]


@pytest.fixture
def archive(tmp_path: Path) -> Archive:
    return Archive(tmp_path / "archive")


def finished(evaluations: Evaluations, archive: Archive, scan: Scan, within_s: float = 60.0) -> EvaluationOut:
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        found = evaluations.get(archive, scan)
        assert found is not None
        if found.state != "running":
            return found
        time.sleep(0.05)
    raise AssertionError(f"the evaluation of scan {scan.id} did not end within {within_s} s")


def test_a_dense_in_plane_scan_is_scored_and_the_result_kept(archive: Archive) -> None:
    dense = in_plane(archive, 1, EVERY_T)
    evaluations = Evaluations()
    started = evaluations.start(archive, dense, ["uniform", "adaptive"], [5, 3, 5], False)
    assert (started.state, started.score, started.of, started.done) == ("running", "cylinder", 4, 0)
    done = finished(evaluations, archive, dense)
    assert done.state == "done"
    assert done.error is None
    assert sorted((s.strategy, s.n) for s in done.scores) == [
        ("adaptive", 3),
        ("adaptive", 5),
        ("uniform", 3),
        ("uniform", 5),
    ]
    assert all(0.0 < s.ssim <= 1.0 and len(s.samples) == s.n for s in done.scores)
    stored = json.loads(evaluation_file(archive, dense).read_text(encoding="utf-8"))
    assert stored["state"] == "done"
    assert Evaluations().get(archive, dense) == done  # another server (a restart) reads it back


def test_what_cannot_be_evaluated_is_refused_before_any_work(archive: Archive) -> None:
    evaluations = Evaluations()
    dense = in_plane(archive, 1, EVERY_T)
    dense.status = "running"
    with pytest.raises(NotPossible, match="scan 1 is running; evaluate it once it is complete"):
        evaluations.start(archive, dense, ["uniform"], [3], False)
    dense.status = "completed"
    with pytest.raises(Invalid, match="strategies: 'oracle' is not one of") as refused:
        evaluations.start(archive, dense, ["oracle"], [3], False)
    assert refused.value.field == "strategies"
    with pytest.raises(Invalid, match="ns: 10 is not between 2 and 9") as refused:
        evaluations.start(archive, dense, ["uniform"], [10], False)
    assert refused.value.field == "ns"
    with pytest.raises(NotPossible, match="scan 2 is not dense: it has 2 of the 9 points of its path"):
        evaluations.start(archive, in_plane(archive, 2, [-20.0, 20.0]), ["uniform"], [2], False)
    plan = HemispherePlan.of("rings:45,45")
    sparse = scan_of(archive, 3, plan, list(plan.pairs[:3]), [1.0, 2.0, 3.0])
    with pytest.raises(NotPossible, match=f"it has 3 of the {len(plan.pairs)} pairs of its hemisphere plan"):
        evaluations.start(archive, sparse, ["uniform"], [2], False)
    assert evaluations.tasks.current == {}
    assert evaluations.get(archive, dense) is None


def test_one_evaluation_per_scan_and_a_few_at_once(archive: Archive, monkeypatch: pytest.MonkeyPatch) -> None:
    go = threading.Event()  # the evaluations stay running until the checks below are done
    real = report.evaluate

    def held(*args: Any, **kwargs: Any) -> Any:
        assert go.wait(60)
        return real(*args, **kwargs)

    monkeypatch.setattr(evaluations_module, "evaluate", held)
    evaluations = Evaluations()
    scans = [in_plane(archive, k, EVERY_T) for k in range(1, MAX_EVALUATIONS + 2)]
    for scan in scans[:MAX_EVALUATIONS]:
        evaluations.start(archive, scan, ["uniform"], [3], False)
    with pytest.raises(NotPossible, match="scan 1 is being evaluated"):
        evaluations.start(archive, scans[0], ["uniform"], [3], False)
    with pytest.raises(NotPossible, match=f"{MAX_EVALUATIONS} evaluations are running"):
        evaluations.start(archive, scans[-1], ["uniform"], [3], False)
    go.set()
    for scan in scans[:MAX_EVALUATIONS]:
        assert finished(evaluations, archive, scan).state == "done"
    evaluations.start(archive, scans[-1], ["uniform"], [3], False)  # room again
    assert finished(evaluations, archive, scans[-1]).state == "done"


def test_a_failure_is_kept_with_its_reason_and_not_where_the_scan_lies(archive: Archive) -> None:
    dense = in_plane(archive, 1, EVERY_T)
    gone = archive.resolve(f"{dense.folder}/{dense.samples[4].image}")
    gone.unlink()  # the rows say it is there: the thread finds out
    evaluations = Evaluations()
    evaluations.start(archive, dense, ["uniform"], [3], False)
    failed = finished(evaluations, archive, dense)
    assert failed.state == "failed"
    assert failed.error is not None
    assert "00004.exr" in failed.error
    assert str(archive.root) not in failed.error
    assert not evaluation_file(archive, dense).exists()
    assert evaluations.get(archive, dense) == failed  # until the next start


def test_a_stored_evaluation_that_cannot_be_read_says_to_run_it_again(archive: Archive) -> None:
    dense = in_plane(archive, 1, EVERY_T)
    evaluation_file(archive, dense).write_text("{not json", encoding="utf-8")
    with pytest.raises(NotPossible, match=r"cannot be read .*POST to run it again"):
        Evaluations().get(archive, dense)


def test_a_hemisphere_evaluation_names_its_reconstructor(archive: Archive) -> None:
    plan = HemispherePlan.of("rings:40,40")  # not within ubo81: the shipped prior does not cover it
    dense = scan_of(archive, 5, plan, list(plan.pairs), [1.0 + k / 10 for k in range(len(plan.pairs))])
    evaluations = Evaluations()
    with pytest.raises(Invalid, match=r"method: the prior prior-ubo81@\w+ covers 6561 pairs") as refused:
        evaluations.start(archive, dense, ["uniform"], [3], False, "prior")
    assert refused.value.field == "method"
    with pytest.raises(Invalid, match="method: 'magic' is not one of auto, interpolation, prior"):
        evaluations.start(archive, dense, ["uniform"], [3], False, "magic")
    started = evaluations.start(archive, dense, ["uniform"], [3], False, "interpolation")
    assert (started.score, started.method) == ("sphere", "interpolation")
    done = finished(evaluations, archive, dense)
    assert done.state == "done"
    assert done.method == "interpolation"
    assert len(done.scores) == 1
    in_plane_scan = in_plane(archive, 6, EVERY_T)
    assert evaluations.start(archive, in_plane_scan, ["uniform"], [3], False).method is None  # no reconstruction


def test_the_api_names_every_reconstructor() -> None:
    from typing import get_args

    from btfscan.api.schemas import MethodName
    from btfscan.reconstruction.methods import METHODS

    assert get_args(MethodName) == tuple(METHODS)


def test_the_default_sample_counts_are_those_that_fit_the_scan(archive: Archive) -> None:
    dense = in_plane(archive, 1, EVERY_T)  # 9 points: the in-plane defaults 10 .. 40 do not fit
    evaluations = Evaluations()
    started = evaluations.start(archive, dense, ["uniform"], None, False)  # before: "ns: 10 is not between 2 and 9"
    assert started.of == 1
    done = finished(evaluations, archive, dense)
    assert (done.state, [s.n for s in done.scores]) == ("done", [4])


def test_a_hemisphere_scan_complete_over_the_pairs_its_rig_reaches_is_evaluated(archive: Archive) -> None:
    plan = HemispherePlan.of("rings:45,45")
    reached = plan.on_rig(Kinematics())  # the light arm cannot stand on the camera: those pairs are left out
    assert 0 < len(reached.pairs) < len(plan.pairs)
    scan = scan_of(archive, 1, plan, list(reached.pairs), [1.0 + k / 9 for k in range(len(reached.pairs))])
    scan.rig = "sim"
    evaluations = Evaluations()
    with pytest.raises(NotPossible, match=f"it has {len(reached.pairs)} of the {len(plan.pairs)} pairs"):
        evaluations.start(archive, scan, ["uniform"], [4], False)  # its rig's reach not known: not dense
    evaluations.start(archive, scan, ["uniform"], [4], False, reach=Kinematics())  # before: refused so
    done = finished(evaluations, archive, scan)
    assert done.state == "done", done.error
    assert [s.n for s in done.scores] == [4]
    assert 0.0 < done.scores[0].ssim <= 1.0
