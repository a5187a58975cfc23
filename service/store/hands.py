"""Users' hands in the store: put, read (the digest alone, or the whole row), list and delete."""

from __future__ import annotations

import sqlalchemy as sa
from sqlalchemy.orm import Session, undefer

from service.store.models import GraspBlockRow, HandRow, PartRow


def put_hand(session: Session, name: str, spec: dict, archive: bytes, sha256: str) -> HandRow:
    """Store a new hand (IntegrityError when the name is taken)."""
    row = HandRow(name=name, spec=spec, archive=archive, sha256=sha256)
    session.add(row)
    session.flush()
    return row


def hand_digest(session: Session, name: str) -> str | None:
    """The stored hand's digest, None when no hand has that name."""
    return session.scalar(sa.select(HandRow.sha256).where(HandRow.name == name))


def get_hand(session: Session, name: str) -> HandRow | None:
    """The stored hand with its archive."""
    return session.scalar(sa.select(HandRow).where(HandRow.name == name).options(undefer(HandRow.archive)))


def hand_names(session: Session) -> list[str]:
    return list(session.scalars(sa.select(HandRow.name).order_by(HandRow.name)))


def delete_hand(session: Session, name: str) -> bool:
    """Remove a stored hand; False when there was none of that name."""
    return session.execute(sa.delete(HandRow).where(HandRow.name == name)).rowcount > 0  # type: ignore[attr-defined]


def parts_planned_for(session: Session, name: str) -> int:
    """How many stored parts hold grasps planned (or imported) for the named hand."""
    label = f'%"hand": "{name}"%'
    parts = session.scalar(sa.select(sa.func.count()).where(PartRow.gripper.like(label)))
    blocks = session.scalar(
        sa.select(sa.func.count(sa.distinct(GraspBlockRow.part_id))).where(
            GraspBlockRow.own_gripper.like(label)
        )
    )
    return int(parts or 0) + int(blocks or 0)
