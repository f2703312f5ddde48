"""Migrations make the schema on SQLite and PostgreSQL; an outdated database is refused with the fix."""

from __future__ import annotations

import pytest
from alembic import command
from sqlalchemy import inspect, select, text
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from btfscan.cli import main
from btfscan.store.db import SchemaOutdated, alembic_config, check_schema, head_revision, make_engine, upgrade
from btfscan.store.models import ApiKey, Job, JobState, RigRow, Role, Sample, Scan


def test_upgrade_makes_every_table_and_the_check_passes(db_url: str) -> None:
    engine = make_engine(db_url)
    with pytest.raises(
        SchemaOutdated,
        match=rf"revision none \(empty\), this btfscan needs {head_revision()}: run `btfscan db upgrade`",
    ):
        check_schema(engine)
    assert upgrade(db_url) == head_revision()
    assert upgrade(db_url) == head_revision()  # idempotent
    check_schema(engine)
    tables = set(inspect(engine).get_table_names())
    assert {"rigs", "jobs", "scans", "samples", "api_keys", "alembic_version"} <= tables
    engine.dispose()


def test_rows_round_trip_and_constraints_hold(db_url: str) -> None:
    upgrade(db_url)
    engine = make_engine(db_url)
    with Session(engine) as s:
        s.add(RigRow(name="sim", config={"stage": "simulated"}))
        s.flush()
        job = Job(rig="sim", plan={"kind": "in-plane"}, strategy="adaptive", n=30, material="green-resin")
        scan = Scan(job=job, rig="sim", material="green-resin", status="running", folder="scans/00001", tags=["demo"])
        scan.samples.append(
            Sample(
                order=0,
                theta_l=89,
                phi_l=180,
                theta_v=79,
                phi_v=180,
                axes={"pan": -79.0},
                exposures=[0.001],
                mean_luminance=0.01,
                image="images/00000.exr",
                sha256="0" * 64,
            )
        )
        s.add_all([scan, ApiKey(name="ada", role=Role.operator, digest="a" * 64)])
        s.commit()
    with Session(engine) as s:
        got = s.scalars(select(Scan)).one()
        assert got.tags == ["demo"]
        assert got.job is not None
        assert got.job.state is JobState.queued
        assert [x.axes for x in got.samples] == [{"pan": -79.0}]
        s.add(
            Sample(
                scan_id=got.id,
                order=0,
                theta_l=1,
                phi_l=0,
                theta_v=1,
                phi_v=0,
                mean_luminance=0,
                image="x",
                sha256="1" * 64,
            )
        )
        with pytest.raises(IntegrityError):  # one sample per order: a resumed scan can never duplicate one
            s.commit()
    engine.dispose()


def test_db_commands(db_url: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["db", "--url", db_url, "status"]) == 0
    assert "revision none, outdated: run `btfscan db upgrade`" in capsys.readouterr().out
    assert main(["db", "--url", db_url, "upgrade"]) == 0
    assert f"is at revision {head_revision()}" in capsys.readouterr().out
    assert main(["db", "--url", db_url, "status"]) == 0
    assert f"revision {head_revision()}, up to date" in capsys.readouterr().out


def test_a_database_with_jobs_migrates_keeping_their_queue_order(db_url: str) -> None:
    command.upgrade(alembic_config(db_url), "0001")
    engine = make_engine(db_url)
    with engine.begin() as conn:
        conn.execute(text("INSERT INTO rigs (name, config, created_at) VALUES ('sim', '{}', '2026-01-01')"))
        for _ in range(3):
            conn.execute(
                text(
                    "INSERT INTO jobs (rig, state, priority, plan, strategy, n, material, notes, created_at) "
                    "VALUES ('sim', 'queued', 0, '{}', 'uniform', 5, 'resin', '', '2026-01-01')"
                )
            )
        conn.execute(
            text(
                "INSERT INTO scans (rig, material, notes, tags, operator, plan, strategy, n, status, folder, "
                "created_at) VALUES ('sim', 'Green Resin', 'holder 4', '[\"Glossy\"]', '', '{}', 'uniform', 5, "
                "'completed', 'scans/000001', '2026-01-01')"
            )
        )
    with pytest.raises(SchemaOutdated):
        check_schema(engine)
    upgrade(db_url)
    check_schema(engine)
    with Session(engine) as s:
        jobs = s.scalars(select(Job).order_by(Job.id)).all()
        assert [j.rank for j in jobs] == [j.id for j in jobs]
        assert all(j.tags == [] and j.operator == "" for j in jobs)
        assert s.get(RigRow, "sim").state == "offline"  # type: ignore[union-attr]
        assert s.get(Scan, 1).search == "green resin holder 4 glossy"  # type: ignore[union-attr]
    engine.dispose()


def test_the_migrations_make_exactly_the_models_schema(db_url: str) -> None:
    from alembic.autogenerate import compare_metadata
    from alembic.runtime.migration import MigrationContext

    from btfscan.store.models import Base

    upgrade(db_url)
    engine = make_engine(db_url)
    with engine.connect() as conn:
        assert compare_metadata(MigrationContext.configure(conn, opts={"compare_type": True}), Base.metadata) == []
    engine.dispose()
