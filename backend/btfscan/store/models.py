"""The archive's schema (SQLAlchemy 2): rigs, jobs, scans, samples and API keys.

Contract: this is the model the code uses; the database gets it only through the Alembic migrations in
`migrations/` (reviewed by hand), and `btfscan.store.db.check_schema` refuses a database that lags behind.
"""

from __future__ import annotations

import enum
from datetime import UTC, datetime
from typing import Any, ClassVar

from sqlalchemy import (
    JSON,
    DateTime,
    Dialect,
    Enum,
    Float,
    ForeignKey,
    Integer,
    MetaData,
    String,
    Text,
    TypeDecorator,
    UniqueConstraint,
    event,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

from btfscan.geometry import Direction

NAMING = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


def utcnow() -> datetime:
    return datetime.now(UTC)


def aware(t: datetime) -> datetime:
    """A stored time as an aware UTC datetime (SQLite hands them back naive)."""
    return t if t.tzinfo is not None else t.replace(tzinfo=UTC)


class UtcDateTime(TypeDecorator[datetime]):
    """A timestamp stored with its time zone and always read back as an aware UTC datetime (SQLite keeps none)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        return None if value is None else aware(value).astimezone(UTC)

    def process_result_value(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        return None if value is None else aware(value).astimezone(UTC)


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING)
    type_annotation_map: ClassVar[dict[Any, Any]] = {dict[str, Any]: JSON, list[Any]: JSON}


class JobState(enum.StrEnum):
    queued = "queued"
    running = "running"
    paused = "paused"
    completed = "completed"
    failed = "failed"
    cancelled = "cancelled"


class Role(enum.StrEnum):
    viewer = "viewer"
    operator = "operator"
    admin = "admin"


class RigRow(Base):
    __tablename__ = "rigs"

    name: Mapped[str] = mapped_column(String(100), primary_key=True)
    config: Mapped[dict[str, Any]] = mapped_column(default=dict)  # stage and camera kinds, limits, exposures
    created_at: Mapped[datetime] = mapped_column(UtcDateTime(), default=utcnow)
    # what the rig's worker last reported (its heartbeat): idle, running, paused, stopped or error
    state: Mapped[str] = mapped_column(String(16), default="offline")
    position: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    message: Mapped[str | None] = mapped_column(Text)
    worker: Mapped[str | None] = mapped_column(String(200))  # host:pid of the worker that owns the rig
    seen_at: Mapped[datetime | None] = mapped_column(UtcDateTime())
    sample_s: Mapped[float | None] = mapped_column(Float)  # measured seconds per sample (move + capture + store)


class Job(Base):
    __tablename__ = "jobs"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    rig: Mapped[str] = mapped_column(ForeignKey("rigs.name"), index=True)
    state: Mapped[JobState] = mapped_column(
        Enum(JobState, native_enum=False, length=16, validate_strings=True), default=JobState.queued, index=True
    )
    priority: Mapped[int] = mapped_column(default=0)
    rank: Mapped[int] = mapped_column(default=0)  # order among queued jobs of equal priority (set to the id)
    operator: Mapped[str] = mapped_column(String(100), default="")
    tags: Mapped[list[Any]] = mapped_column(default=list)
    plan: Mapped[dict[str, Any]] = mapped_column(deferred=True)  # thousands of pairs: loaded only when read
    strategy: Mapped[str] = mapped_column(String(40))
    n: Mapped[int]
    until: Mapped[float | None] = mapped_column(Float)  # stop when the estimated sphere score reaches it (n: ceiling)
    material: Mapped[str] = mapped_column(String(200))
    notes: Mapped[str] = mapped_column(Text, default="")
    error: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(UtcDateTime(), default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(UtcDateTime())
    finished_at: Mapped[datetime | None] = mapped_column(UtcDateTime())
    scan: Mapped[Scan | None] = relationship(back_populates="job")


class Scan(Base):
    """An archive entry: one folder in the dataset format, plus what it was for and how it went."""

    __tablename__ = "scans"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    job_id: Mapped[int | None] = mapped_column(ForeignKey("jobs.id"), unique=True)
    rig: Mapped[str | None] = mapped_column(String(100), index=True)
    material: Mapped[str] = mapped_column(String(200), index=True)
    notes: Mapped[str] = mapped_column(Text, default="")
    tags: Mapped[list[Any]] = mapped_column(default=list)
    operator: Mapped[str] = mapped_column(String(100), default="")
    plan: Mapped[dict[str, Any]] = mapped_column(default=dict)
    strategy: Mapped[str] = mapped_column(String(40), default="")
    n: Mapped[int] = mapped_column(default=0)
    until: Mapped[float | None] = mapped_column(Float)
    # a scan with a quality target: each estimate of its sphere score ({samples, sphere, method}), oldest first
    estimates: Mapped[list[Any] | None] = mapped_column(JSON)
    status: Mapped[str] = mapped_column(String(16), index=True)
    folder: Mapped[str] = mapped_column(String(300), unique=True)  # relative to the archive root
    search: Mapped[str] = mapped_column(Text, default="")  # lower-cased material, notes and tags, kept by `_searchable`
    created_at: Mapped[datetime] = mapped_column(UtcDateTime(), default=utcnow, index=True)
    started_at: Mapped[datetime | None] = mapped_column(UtcDateTime())
    finished_at: Mapped[datetime | None] = mapped_column(UtcDateTime())
    # camera mode: the calibration the images were processed with, their unit, colour matrix, white reference
    processing: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    # an imported scan: where it came from (a Bonn zip's file, what its images were, the pairs it held)
    source: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    job: Mapped[Job | None] = relationship(back_populates="scan")
    samples: Mapped[list[Sample]] = relationship(back_populates="scan", order_by="Sample.order")


class Sample(Base):
    __tablename__ = "samples"
    __table_args__ = (UniqueConstraint("scan_id", "order", name="uq_samples_scan_id_order"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    scan_id: Mapped[int] = mapped_column(ForeignKey("scans.id", ondelete="CASCADE"), index=True)
    order: Mapped[int]
    theta_l: Mapped[float] = mapped_column(Float)
    phi_l: Mapped[float] = mapped_column(Float)
    theta_v: Mapped[float] = mapped_column(Float)
    phi_v: Mapped[float] = mapped_column(Float)
    axes: Mapped[dict[str, Any]] = mapped_column(default=dict)  # pan, tilt, roll, light actually reached
    exposures: Mapped[list[Any]] = mapped_column(default=list)  # seconds
    mean_luminance: Mapped[float] = mapped_column(Float)
    image: Mapped[str] = mapped_column(String(300))  # relative to the scan folder
    sha256: Mapped[str] = mapped_column(String(64))
    captured_at: Mapped[datetime] = mapped_column(UtcDateTime(), default=utcnow)
    # camera mode: how the image was placed on the texel grid (method, residual in texels, markers found)
    registration: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    scan: Mapped[Scan] = relationship(back_populates="samples")

    def directions(self) -> tuple[Direction, Direction]:
        """(light, view) of the sample."""
        return Direction(self.theta_l, self.phi_l), Direction(self.theta_v, self.phi_v)


class CalibrationRow(Base):
    """A rig's calibration: its folder under the archive (`calibration/<rig>/<time>/`) and what each part
    found. The newest row of a rig is the calibration its scans use."""

    __tablename__ = "calibrations"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    rig: Mapped[str] = mapped_column(String(100), index=True)
    folder: Mapped[str] = mapped_column(String(300), unique=True)  # relative to the archive root
    made_at: Mapped[datetime] = mapped_column(UtcDateTime(), default=utcnow, index=True)
    by: Mapped[str] = mapped_column(String(100), default="")
    parts: Mapped[dict[str, Any]] = mapped_column(default=dict)  # per step: when, residuals, images used


class ApiKey(Base):
    __tablename__ = "api_keys"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(100))
    role: Mapped[Role] = mapped_column(Enum(Role, native_enum=False, length=16, validate_strings=True))
    digest: Mapped[str] = mapped_column(String(64), unique=True)  # SHA-256 of the key; the key itself is never kept
    created_at: Mapped[datetime] = mapped_column(UtcDateTime(), default=utcnow)
    revoked_at: Mapped[datetime | None] = mapped_column(UtcDateTime())


class Event(Base):
    """Something a client watching the rigs should hear about: a job's state, a stored sample, a rig's state.

    Written in the same transaction as the change it reports, so an event exists exactly when its change does;
    the API streams them to WebSocket clients by id, which is also how a late client catches up.
    """

    __tablename__ = "events"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    kind: Mapped[str] = mapped_column(String(16))  # job, sample, rig
    job_id: Mapped[int | None] = mapped_column(Integer, index=True)
    rig: Mapped[str | None] = mapped_column(String(100))
    payload: Mapped[dict[str, Any]]
    created_at: Mapped[datetime] = mapped_column(UtcDateTime(), default=utcnow)


class RigCommand(Base):
    """An order for a rig's worker from the API (stop, home, move), wherever the worker runs."""

    __tablename__ = "rig_commands"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    rig: Mapped[str] = mapped_column(ForeignKey("rigs.name"), index=True)
    kind: Mapped[str] = mapped_column(String(16))  # stop, home, move
    args: Mapped[dict[str, Any]] = mapped_column(default=dict)
    state: Mapped[str] = mapped_column(String(16), default="pending", index=True)  # pending, done, failed
    result: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    error: Mapped[str | None] = mapped_column(Text)
    by: Mapped[str] = mapped_column(String(100), default="")
    created_at: Mapped[datetime] = mapped_column(UtcDateTime(), default=utcnow)
    done_at: Mapped[datetime | None] = mapped_column(UtcDateTime())


@event.listens_for(Scan, "before_insert")
@event.listens_for(Scan, "before_update")
def _searchable(_mapper: Any, _connection: Any, scan: Scan) -> None:
    """What the archive's text search looks in, one column so a search is one LIKE per row."""
    scan.search = " ".join([scan.material or "", scan.notes or "", *(str(t) for t in scan.tags or [])]).lower()
