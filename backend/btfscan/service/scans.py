"""A stored scan's plan read back, and where each of its samples sits on it.

Contract: `scan_plan` is None for a plan that no longer parses (it is kept as stored, not refused), and
`position` is None for a sample that is not on the plan given; neither raises.
"""

from __future__ import annotations

from btfscan.geometry import InPlanePath
from btfscan.plans import Plan, plan_from_json
from btfscan.store.models import Sample, Scan


def scan_plan(scan: Scan) -> Plan | None:
    """The scan's plan, if it still parses."""
    try:
        return plan_from_json(scan.plan)
    except ValueError:
        return None


def scan_path(scan: Scan) -> InPlanePath | None:
    """The scan's in-plane path (what the cylinder needs), if its plan is one."""
    plan = scan_plan(scan)
    return plan if isinstance(plan, InPlanePath) else None


def position(plan: Plan | None, sample: Sample) -> float | None:
    """The sample's position on `plan` (t in-plane, the pair's index otherwise), if it is on it."""
    if plan is None:
        return None
    try:
        return plan.t_of(*sample.directions())
    except ValueError:
        return None
