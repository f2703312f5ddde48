"""A job's plan, whatever its kind: the in-plane path, an explicit list of (light, view) pairs, or a hemisphere.

`plan_from_json(obj)` reads the JSON a job stores (`kind`: "in-plane", the default; "directions";
"hemisphere"). `bind(plan, reach)` is the plan as a rig runs it (`reach`: what its kinematics say it reaches):
a hemisphere without the pairs the rig cannot reach (kept with their reasons); the 1-D kinds are refused by
validation if any point is out of reach, so they are unchanged.
"""

from __future__ import annotations

import functools
import json

from btfscan.geometry import DirectionList, InPlanePath
from btfscan.hemisphere import HemispherePlan, Reach

Plan = InPlanePath | DirectionList | HemispherePlan
KINDS = ("in-plane", "directions", "hemisphere")


def plan_from_json(obj: object) -> Plan:
    """A job's plan from its JSON; a `ValueError` names what is wrong."""
    kind = obj.get("kind") if isinstance(obj, dict) else None
    if isinstance(obj, dict) and kind == "directions":
        return DirectionList.from_json(obj)
    if isinstance(obj, dict) and kind == "hemisphere":
        return HemispherePlan.from_json(obj)
    if isinstance(obj, dict) and kind not in ("in-plane", None):
        raise ValueError(f"plan kind {kind!r} is not supported ({', '.join(repr(k) for k in KINDS)})")
    return InPlanePath.from_json(obj)


def bind(plan: Plan, reach: Reach) -> Plan:
    """The plan as a rig that reaches what `reach` says runs it (a hemisphere: without the pairs it cannot
    reach). Cached: every listing of a job and every worker start binds its plan again, and plans and rigs are
    few."""
    if not isinstance(plan, HemispherePlan):
        return plan
    if plan.excluded:
        raise ValueError("the plan is bound to a rig already")
    return _on_rig(json.dumps(plan.to_json(), sort_keys=True), reach)


@functools.lru_cache(maxsize=64)
def _on_rig(plan: str, reach: Reach) -> HemispherePlan:
    return HemispherePlan.from_json(json.loads(plan)).on_rig(reach)
