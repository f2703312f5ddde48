"""API keys: made once and shown once, kept only as a SHA-256 digest, each with a role.

Contract: `create_key` returns the key itself (the only time it exists outside its holder); `authenticate`
finds the live key a presented string belongs to, or None. Roles rank viewer < operator < admin.
"""

from __future__ import annotations

import hashlib
import secrets

from sqlalchemy import select
from sqlalchemy.orm import Session

from btfscan.store.models import ApiKey, Role, utcnow

PREFIX = "btf_"
RANK = {Role.viewer: 0, Role.operator: 1, Role.admin: 2}


def digest(key: str) -> str:
    return hashlib.sha256(key.encode()).hexdigest()


def create_key(session: Session, name: str, role: Role) -> tuple[ApiKey, str]:
    key = PREFIX + secrets.token_urlsafe(32)
    row = ApiKey(name=name, role=role, digest=digest(key))
    session.add(row)
    session.commit()
    return row, key


def authenticate(session: Session, key: str) -> ApiKey | None:
    row = session.scalars(select(ApiKey).where(ApiKey.digest == digest(key))).first()
    if row is None or row.revoked_at is not None:
        return None
    return row


def allows(role: Role, needed: Role) -> bool:
    return RANK[role] >= RANK[needed]


def revoke(session: Session, key_id: int) -> ApiKey | None:
    row = session.get(ApiKey, key_id)
    if row is not None and row.revoked_at is None:
        row.revoked_at = utcnow()
        session.commit()
    return row
