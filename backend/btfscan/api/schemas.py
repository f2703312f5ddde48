"""The API's request and response bodies: every route returns one of these (or a file of a declared type)."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Discriminator, Field, Tag

from btfscan.store.models import JobState, Role

M = TypeVar("M", bound=BaseModel)


def build(model: type[M], obj: object, **given: Any) -> M:
    """`model` from the attributes of `obj` that it has fields for, with `given` for the rest."""
    return model(**{name: getattr(obj, name) for name in model.model_fields if name not in given}, **given)


class ErrorOut(BaseModel):
    detail: str = Field(description="what is wrong, in words")
    field: str | None = Field(None, description="the request field at fault, when one is")


class HealthOut(BaseModel):
    status: Literal["ok"]
    version: str
    schema_revision: str
    database: str
    workers: list[str]


class MeOut(BaseModel):
    role: Role | None = Field(description="the role of the key presented; null when anonymous")
    key_name: str | None
    anonymous_read: bool
    can: dict[str, bool] = Field(description="read, submit, control (pause/cancel/move), admin")


class PlanIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kind: Literal["in-plane"] = "in-plane"
    start: float = Field(-79.0, description="first signed view angle t, degrees")
    stop: float = Field(79.0, description="last signed view angle t, degrees")
    resolution: float = Field(1.0, gt=0, description="grid step of t, degrees")
    light_offset: float = Field(-10.0, description="light at t + light_offset, degrees")


class DirectionIn(BaseModel):
    theta: float = Field(ge=0, le=90)
    phi: float


class PairIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    light: DirectionIn
    view: DirectionIn


class DirectionsPlanIn(BaseModel):
    """Explicit (light, view) pairs, visited as a path in the order given (t = the position in the list)."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["directions"]
    directions: list[PairIn] = Field(min_length=2, max_length=10_000)


def _plan_kind(value: Any) -> str | None:
    """The plan's kind; a plan without one is the in-plane path."""
    kind = value.get("kind", "in-plane") if isinstance(value, dict) else getattr(value, "kind", None)
    return kind if isinstance(kind, str) else None


class JobIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    rig: str = Field(min_length=1, max_length=100)
    plan: Annotated[
        Annotated[PlanIn, Tag("in-plane")] | Annotated[DirectionsPlanIn, Tag("directions")],
        Discriminator(
            _plan_kind,
            custom_error_type="plan_kind",
            custom_error_message="the plan's kind must be 'in-plane' (the default) or 'directions'",
        ),
    ] = Field(default_factory=lambda: PlanIn())
    strategy: str = "adaptive"
    n: int = Field(30, ge=1)
    material: str = Field(min_length=1, max_length=200)
    notes: str = Field("", max_length=10_000)
    tags: list[str] = Field(default_factory=list, max_length=50)
    priority: int = Field(0, ge=-100, le=100)


class JobPatch(BaseModel):
    model_config = ConfigDict(extra="forbid")
    priority: int | None = Field(None, ge=-100, le=100)
    notes: str | None = Field(None, max_length=10_000)


class EstimateOut(BaseModel):
    seconds: float
    samples: int
    basis: Literal["measured", "motion model"]


class JobOut(BaseModel):
    id: int
    rig: str
    state: JobState
    priority: int
    plan: dict[str, Any]
    strategy: str
    n: int
    material: str
    notes: str
    tags: list[str]
    operator: str
    error: str | None
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    scan_id: int | None
    done: int = Field(description="samples stored so far")
    eta_s: float | None = Field(description="seconds to go, for a queued, running or paused job")
    queue_position: int | None = Field(description="0 = next to run on its rig, for a queued job")


class QueueIn(BaseModel):
    order: list[int] = Field(description="every queued job of the rig, in the order wanted")


class AxisOut(BaseModel):
    low: float | None
    high: float | None
    resolution: float
    speed: float
    accel: float


class RigOut(BaseModel):
    name: str
    state: Literal["offline", "idle", "running", "paused", "error", "stopped"]
    message: str | None
    stage: str
    camera: str
    axes: dict[str, AxisOut]
    exposures_s: list[float]
    position: dict[str, float] | None
    seen_at: datetime | None
    worker: str | None
    job_id: int | None
    queued: int
    sample_s: float | None


class MoveIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    light: DirectionIn | None = None
    view: DirectionIn | None = None
    axes: dict[str, float] | None = Field(None, description="pan, tilt, roll, light in degrees (instead of directions)")


class CommandOut(BaseModel):
    id: int
    rig: str
    kind: str
    state: str
    result: dict[str, Any] | None
    error: str | None


class SampleOut(BaseModel):
    order: int
    theta_l: float
    phi_l: float
    theta_v: float
    phi_v: float
    t: float | None = Field(description="signed view angle on the scan's in-plane path")
    axes: dict[str, float]
    exposures: list[float]
    mean_luminance: float
    image: str
    sha256: str
    captured_at: datetime


class ScanOut(BaseModel):
    id: int
    job_id: int | None
    rig: str | None
    material: str
    notes: str
    tags: list[str]
    operator: str
    plan: dict[str, Any]
    strategy: str
    n: int
    status: str
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    samples: int
    evaluated: bool = Field(description="an evaluation of this (dense) scan is stored: GET .../evaluation")


class ScanPage(BaseModel):
    items: list[ScanOut]
    total: int
    limit: int
    offset: int


class ScanPatch(BaseModel):
    model_config = ConfigDict(extra="forbid")
    material: str | None = Field(None, min_length=1, max_length=200)
    notes: str | None = Field(None, max_length=10_000)
    tags: list[str] | None = Field(None, max_length=50)


class EvaluationIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    strategies: list[str] = Field(default_factory=lambda: ["adaptive", "paper", "uniform"], min_length=1)
    ns: list[int] = Field(default_factory=lambda: [10, 20, 30, 40], min_length=1, max_length=40)
    flip: bool = False


class ScoreOut(BaseModel):
    strategy: str
    n: int
    ssim: float
    flip: float | None
    samples: list[float]


class EvaluationOut(BaseModel):
    scan_id: int
    material: str
    scores: list[ScoreOut]
    created_at: datetime


class KeyIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str = Field(min_length=1, max_length=100)
    role: Role


class KeyOut(BaseModel):
    id: int
    name: str
    role: Role
    created_at: datetime
    revoked_at: datetime | None


class NewKeyOut(KeyOut):
    key: str = Field(description="the key itself: shown this once, kept only as a digest")
