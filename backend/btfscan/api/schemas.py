"""The API's request and response bodies: every route returns one of these (or a file of a declared type)."""

from __future__ import annotations

import re
from datetime import UTC, datetime
from typing import Annotated, Any, Literal, TypeVar, get_args

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    PlainValidator,
    StrictBool,
    StrictFloat,
    Tag,
    WithJsonSchema,
    field_validator,
)

from btfscan.service.jobs import MAX_PLAN_POINTS, MAX_TAGS
from btfscan.store.models import JobState, Role

M = TypeVar("M", bound=BaseModel)


def build(model: type[M], obj: object, **given: Any) -> M:
    """`model` from the attributes of `obj` that it has fields for, with `given` for the rest."""
    return model(**{name: getattr(obj, name) for name in model.model_fields if name not in given}, **given)


def _not_a_truth_value(value: object) -> object:
    if isinstance(value, bool | str):  # JSON true is not 1, "3" is not 3 (while 3.0 is, as in JSON Schema)
        raise ValueError("a whole number is needed")
    return value


WholeNumber = Annotated[int, BeforeValidator(_not_a_truth_value)]
StrategyName = Literal["adaptive", "paper", "uniform"]  # btfscan.sampling.STRATEGIES (a test keeps them equal)
STRATEGY_NAMES: tuple[StrategyName, ...] = get_args(StrategyName)
TagText = Annotated[str, Field(max_length=100)]

_ISO = re.compile(r"^\d{4}-\d{2}-\d{2}([T ]\d{2}:\d{2}(:\d{2}(\.\d{1,6})?)?)?(Z|[+-]\d{2}(:?\d{2})?)?$")


def iso_time(value: object) -> datetime:
    """An ISO 8601 date (and time), as UTC; a time without an offset is UTC. Numbers are not dates."""
    if isinstance(value, datetime):
        moment = value
    elif isinstance(value, str) and _ISO.match(value):
        try:
            moment = datetime.fromisoformat(value)
        except ValueError as e:
            raise ValueError(f"not a date and time ({e})") from None
    else:
        raise ValueError("an ISO 8601 date and time is needed, such as 2026-12-13T09:30:00Z")
    if moment.tzinfo is None:
        moment = moment.replace(tzinfo=UTC)
    try:
        return moment.astimezone(UTC)
    except OverflowError:
        raise ValueError("outside the years 1 to 9999 once taken to UTC") from None


IsoTime = Annotated[datetime, PlainValidator(iso_time), WithJsonSchema({"type": "string", "format": "date-time"})]


def has_nul(value: object) -> bool:
    """Whether a text, or any text inside a list or a mapping, holds a NUL character (PostgreSQL cannot
    store one in a text column, and no name or note needs one)."""
    if isinstance(value, str):
        return "\x00" in value
    if isinstance(value, list | tuple):
        return any(has_nul(v) for v in value)
    if isinstance(value, dict):
        return any(has_nul(k) or has_nul(v) for k, v in value.items())
    return False


class Input(BaseModel):
    """A request body: no text in it may hold a NUL character (a 422 naming the field)."""

    @field_validator("*", mode="after")
    @classmethod
    def _no_nul(cls, value: Any) -> Any:
        if has_nul(value):
            raise ValueError("text must not contain NUL characters")
        return value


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


MAX_EXCLUDED_SHOWN = 100


class PlanIn(Input):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    kind: Literal["in-plane"] = "in-plane"
    start: StrictFloat = Field(-79.0, ge=-90, le=90, description="first signed view angle t, degrees")
    stop: StrictFloat = Field(79.0, ge=-90, le=90, description="last signed view angle t, degrees")
    resolution: StrictFloat = Field(
        1.0, ge=0.001, le=180, description="grid step of t, degrees (no finer than the rig's axes can step)"
    )
    light_offset: StrictFloat = Field(-10.0, ge=-180, le=180, description="light at t + light_offset, degrees")


class DirectionIn(Input):
    model_config = ConfigDict(allow_inf_nan=False)
    theta: StrictFloat = Field(ge=0, le=90)
    phi: StrictFloat = Field(ge=0, lt=360, description="azimuth, degrees in [0, 360)")


class PairIn(Input):
    model_config = ConfigDict(extra="forbid")
    light: DirectionIn
    view: DirectionIn


class DirectionsPlanIn(Input):
    """Explicit (light, view) pairs, visited as a path in the order given (t = the position in the list)."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["directions"]
    directions: list[PairIn] = Field(min_length=2, max_length=MAX_PLAN_POINTS)


class RingsIn(Input):
    """Rings every theta_step degrees up to theta_max, round(360 sin(theta) / theta_step) azimuths each."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    theta_step: StrictFloat = Field(gt=0, le=90, description="degrees between rings (and along each ring)")
    theta_max: StrictFloat = Field(ge=0, le=90, description="the outermost ring's theta, degrees")


DirectionSetIn = Annotated[
    Literal["ubo81"] | RingsIn,
    Field(description="'ubo81' (the Bonn UBO2003 set, 81 directions) or rings {theta_step, theta_max}"),
]


class HemispherePlanIn(Input):
    """Every (light, view) pair of two direction sets, views outer and lights inner; the pairs the rig cannot
    reach are left out (the estimate names them)."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["hemisphere"]
    lights: DirectionSetIn = "ubo81"
    views: DirectionSetIn = "ubo81"


def _plan_kind(value: Any) -> str | None:
    """The plan's kind; a plan without one is the in-plane path."""
    kind = value.get("kind", "in-plane") if isinstance(value, dict) else getattr(value, "kind", None)
    return kind if isinstance(kind, str) else None


class JobIn(Input):
    model_config = ConfigDict(extra="forbid")
    rig: str = Field(min_length=1, max_length=100)
    plan: Annotated[
        Annotated[PlanIn, Tag("in-plane")]
        | Annotated[DirectionsPlanIn, Tag("directions")]
        | Annotated[HemispherePlanIn, Tag("hemisphere")],
        Discriminator(
            _plan_kind,
            custom_error_type="plan_kind",
            custom_error_message="the plan's kind must be 'in-plane' (the default), 'directions' or 'hemisphere'",
        ),
    ] = Field(default_factory=lambda: PlanIn())
    strategy: StrategyName = "adaptive"
    n: WholeNumber = Field(30, ge=1, le=MAX_PLAN_POINTS)
    until: float | None = Field(
        None,
        gt=0.0,
        le=1.0,
        description="a hemisphere plan: stop when the scan's estimate of its sphere score reaches this (n the ceiling)",
    )
    material: str = Field(min_length=1, max_length=200)
    notes: str = Field("", max_length=10_000)
    tags: list[TagText] = Field(default_factory=list, max_length=MAX_TAGS)
    priority: WholeNumber = Field(0, ge=-100, le=100)


class JobPatch(Input):
    model_config = ConfigDict(extra="forbid")
    priority: WholeNumber | None = Field(None, ge=-100, le=100)
    notes: str | None = Field(None, max_length=10_000)


class ExcludedOut(BaseModel):
    light: DirectionIn
    view: DirectionIn
    reason: str = Field(description="why the rig cannot reach the pair, from its kinematics")


class EstimateOut(BaseModel):
    seconds: float
    samples: int
    basis: Literal["measured", "motion model"]
    points: int = Field(description="the points of the plan the rig runs (a hemisphere: the pairs it reaches)")
    excluded_count: int = Field(0, description="pairs of a hemisphere plan the rig cannot reach")
    excluded: list[ExcludedOut] = Field(
        default_factory=list, description=f"the first {MAX_EXCLUDED_SHOWN} of those, each with its reason"
    )


class JobPlanOut(BaseModel):
    plan: dict[str, Any] = Field(description="the plan as submitted")
    points: int = Field(description="the points the rig runs (a hemisphere: the pairs it reaches)")
    excluded: list[ExcludedOut] = Field(description="a hemisphere's pairs the rig cannot reach, with the reasons")


class JobOut(BaseModel):
    id: int
    rig: str
    state: JobState
    priority: int
    plan: dict[str, Any] = Field(
        description="the plan as submitted; an explicit list as {kind, count} (the list: GET /api/jobs/{id}/plan)"
    )
    strategy: str
    n: int
    until: float | None = Field(None, description="the quality target it stops at, if any")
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
    pausing: bool = Field(
        False,
        description="paused, but the sample in flight is still being taken (`done` grows by one; its scan says "
        '"pausing" until then)',
    )
    eta_s: float | None = Field(description="seconds to go, for a queued, running or paused job")
    queue_position: int | None = Field(description="0 = next to run on its rig, for a queued job")


class QueueIn(Input):
    order: list[WholeNumber] = Field(description="every queued job of the rig, in the order wanted")


class AxisOut(BaseModel):
    low: float | None
    high: float | None
    resolution: float
    speed: float
    accel: float


class CalibrationOut(BaseModel):
    id: int
    folder: str = Field(description="relative to the archive: calibration/<rig>/<UTC time>/ (calibration.json, images)")
    made_at: datetime
    by: str
    parts: dict[str, Any] = Field(
        description="per step (dark, flat, camera, rig, colour): when it was made, a summary, residuals, images used"
    )


class RigOut(BaseModel):
    name: str
    state: Literal["offline", "idle", "running", "paused", "error", "stopped"]
    message: str | None
    stage: str
    camera: str
    materials: list[str] | None = Field(
        description="a simulated rig: the materials its virtual camera renders when a job names one (besides "
        "these, every random:SEED); null on a real camera, which sees what is mounted"
    )
    default_material: str | None = Field(
        description="a simulated rig: what it renders for a job whose material is none of `materials`"
    )
    axes: dict[str, AxisOut]
    exposures_s: list[float]
    position: dict[str, float] | None
    seen_at: datetime | None
    worker: str | None
    job_id: int | None
    queued: int
    sample_s: float | None
    needs_calibration: bool = Field(
        description="the camera gives raw frames a calibration turns into texture-space images (camera mode)"
    )
    calibration: CalibrationOut | None = Field(description="the rig's newest calibration, if any")


class MoveIn(Input):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    light: DirectionIn | None = None
    view: DirectionIn | None = None
    axes: dict[str, StrictFloat] | None = Field(
        None, description="pan, tilt, roll, light in degrees (instead of directions)"
    )


class EventOut(BaseModel):
    id: int
    kind: Literal["job", "sample", "rig", "retry", "queue", "calibration"]
    job: int | None
    rig: str | None
    at: datetime
    text: str = Field(description="the event in words, as the dashboard's log shows it")
    data: dict[str, Any] = Field(description="the event as the WebSocket sends it")


class CommandOut(BaseModel):
    id: int
    rig: str
    kind: str
    state: str
    result: dict[str, Any] | None
    error: str | None


class RegistrationOut(BaseModel):
    method: Literal["markers", "pose"] = Field(
        description="markers: the calibrated pose refined by the plate's markers; pose: the pose alone (grazing)"
    )
    residual_texels: float = Field(
        description="the registration's standard error over the sample, in texels rms (0 placed by the pose alone)"
    )
    markers: int = Field(description="how many of the plate's markers were found")
    mount: str | None = Field(
        None,
        description="where the plate was taken to sit on the stage: 'calibrated', or 'carried from N samples' (where "
        "the scan's earlier samples' markers found it); none for samples processed before it was said",
    )
    clipped: float | None = Field(
        None,
        description="fraction of the sample's texels saturated even at the shortest exposure (their values are "
        "floors); none for samples processed before it was measured",
    )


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
    registration: RegistrationOut | None = Field(
        None, description="camera mode: how the image was placed on the texel grid"
    )


class QualityOut(BaseModel):
    samples: int = Field(description="the measured pairs it was made from")
    sphere: float = Field(description="the estimated sphere score of the scan's reconstruction (1: as the dense scan)")
    method: str = Field(description="the reconstructor it is of: the one that cross-validates best")
    views_measured: bool = Field(
        True,
        description="every view of the scan's layout had a sample: before that the scan does not stop on the "
        "estimate (it cannot see the views not measured yet)",
    )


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
    until: float | None = Field(None, description="the quality target the scan stops at, if any")
    estimates: list[QualityOut] | None = Field(
        None, description="a scan with a target: each estimate of its sphere score, at each batch's end, oldest first"
    )
    status: str
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    samples: int
    evaluated: bool = Field(description="an evaluation of this (dense) scan is stored: GET .../evaluation")
    reconstructed: bool = Field(
        False, description="a reconstruction of this (hemisphere) scan is stored: GET .../reconstruction"
    )
    processing: dict[str, Any] | None = Field(
        None,
        description="camera mode: the calibration its images were made with, their unit (reflectance factor), "
        "the colour matrix and the white reference's reflectance",
    )


class ScanScoreOut(BaseModel):
    scan: int
    reference: int = Field(description="the dense scan it is scored against")
    samples: int
    ssim: float = Field(description="SSIM of the interpolated cylinder against the dense scan's (1: the same)")
    flip: float | None = Field(description="FLIP error of the same (0: the same); null where FLIP is not installed")


class ExposureOut(BaseModel):
    white: float = Field(description="linear luminance shown as white when one exposure is shared by the scan")
    samples: int = Field(description="how many samples it was taken over")


class ScanPage(BaseModel):
    items: list[ScanOut]
    total: int
    limit: int
    offset: int


class ScanPatch(Input):
    model_config = ConfigDict(extra="forbid")
    material: str | None = Field(None, min_length=1, max_length=200)
    notes: str | None = Field(None, max_length=10_000)
    tags: list[TagText] | None = Field(None, max_length=MAX_TAGS)


MethodName = Literal["auto", "interpolation", "prior"]  # btfscan.reconstruction.methods.METHODS (a test checks)


class EvaluationIn(Input):
    model_config = ConfigDict(extra="forbid")
    strategies: list[StrategyName] = Field(default_factory=lambda: list(STRATEGY_NAMES), min_length=1, max_length=3)
    ns: list[Annotated[WholeNumber, Field(ge=2, le=MAX_PLAN_POINTS)]] | None = Field(
        None,
        min_length=1,
        max_length=40,
        description="sample counts (default: 10, 20, 30, 40 in-plane; 2, 5 and 10 % of a hemisphere plan)",
    )
    flip: StrictBool = Field(False, description="in-plane: FLIP beside SSIM")
    method: MethodName = Field(
        "auto", description="hemisphere: the reconstructor of the pairs not sampled (auto: chosen per scan)"
    )


class ReconstructionIn(Input):
    model_config = ConfigDict(extra="forbid")
    method: MethodName = Field("auto", description="the reconstructor (auto: the one that cross-validates best)")


class KeyIn(Input):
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
