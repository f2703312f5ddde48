"""/api/scans/{id}/evaluation: evaluate an archived dense scan in the background (`btfscan evaluate` on the
server) and follow it; the work is `btfscan.service.evaluations`'s.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body

from btfscan.api.deps import ApiError, Db, DbId, Operator, State, Viewer
from btfscan.api.routes_scans import scan_row
from btfscan.api.schemas import EvaluationIn
from btfscan.service.evaluations import EvaluationOut

router = APIRouter(prefix="/api", tags=["scans"])


@router.post("/scans/{scan_id:id}/evaluation", response_model=EvaluationOut, status_code=202)
def run_evaluation(
    scan_id: DbId, _: Operator, state: State, session: Db, body: Annotated[EvaluationIn | None, Body()] = None
) -> EvaluationOut:
    """Start `btfscan evaluate` on an archived dense scan, in the background: each strategy at each n, scored on
    the cylinder (in-plane) or the sphere (hemisphere). Answers at once (202) with the evaluation running;
    GET this address for its progress and, once done, its scores. Without a body: every strategy at the
    default sample counts."""
    body = body or EvaluationIn()
    scan = scan_row(session, scan_id)
    spec = state.specs.get(scan.rig) if scan.rig is not None else None  # its rig's reach, if it is configured
    reach = spec.kinematics if spec is not None else None
    return state.evaluations.start(state.archive, scan, list(body.strategies), body.ns, body.flip, body.method, reach)


@router.get("/scans/{scan_id:id}/evaluation", response_model=EvaluationOut)
def get_evaluation(scan_id: DbId, _: Viewer, state: State, session: Db) -> EvaluationOut:
    """The scan's evaluation: running (with its progress), failed (with the error), or done (its scores)."""
    found = state.evaluations.get(state.archive, scan_row(session, scan_id))
    if found is None:
        raise ApiError(404, f"scan {scan_id} has not been evaluated (POST to this address to run it)")
    return found
