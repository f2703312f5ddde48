"""The scan archive's storage: SQLAlchemy models, engines for SQLite and PostgreSQL, Alembic migrations."""
