"""First-run data: the built-in task catalog, its rubrics and a first admin account."""

from __future__ import annotations

import secrets

from sqlalchemy import inspect, select
from sqlalchemy.orm import Session

from backend.auth import service as auth_service
from backend.auth.models import Role, User
from backend.fleet.models import Task


def seed_tasks(db: Session) -> list[str]:
    """Insert or refresh the built-in tasks from the simulator's registry; returns their names."""
    from sim_fleet.tasks import list_tasks

    names = []
    for spec in list_tasks():
        row = db.scalar(select(Task).where(Task.name == spec.name))
        if row is None:
            row = Task(name=spec.name)
            db.add(row)
        row.title = spec.title
        row.instructions = spec.instructions
        row.subtasks = list(spec.subtasks)
        row.nominal_duration_s = float(spec.nominal_duration_s)
        row.arms = len(spec.arms)
        names.append(spec.name)
    db.flush()
    seed_rubrics(db)
    return names


def seed_rubrics(db: Session) -> None:
    """Version 1 of each task's rubric (``backend.labeling.rubric_catalog``) where it has
    none; seeding again adds no version. A database not yet migrated to 0006 (the migration
    tests seed older revisions) has no rubric table and gets none."""
    from backend.labeling import service as labeling
    from backend.labeling.models import Rubric
    from backend.labeling.rubric_catalog import seed_questions

    if not inspect(db.connection()).has_table(Rubric.__tablename__):
        return
    for row in db.scalars(select(Task)):
        labeling.seed_rubric(db, row, seed_questions(row.name, list(row.subtasks)))
    db.flush()


def ensure_first_admin(db: Session, username: str = "admin") -> str | None:
    """Create the first admin if no admin exists. Returns the generated password, else None."""
    for user in db.scalars(select(User)):
        if Role.admin.value in user.roles:
            return None
    password = secrets.token_urlsafe(12)
    auth_service.create_user(
        db, username=username, password=password, roles=[r.value for r in Role]
    )
    return password
