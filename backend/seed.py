"""First-run data: the built-in task catalog and a first admin account."""

from __future__ import annotations

import secrets

from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.auth import service as auth_service
from backend.auth.models import Role, User
from backend.fleet.models import Task


def default_rubric(subtasks: list[str]) -> list[dict[str, object]]:
    """One weighted yes/no question per subtask plus one on overall execution quality."""
    questions: list[dict[str, object]] = [
        {"question": f"Was '{name.replace('_', ' ')}' completed?", "weight": 1.0, "subtask": i}
        for i, name in enumerate(subtasks)
    ]
    questions.append(
        {
            "question": "Was the task done without drops or collisions?",
            "weight": 0.5,
            "subtask": None,
        }
    )
    return questions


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
        if not row.rubric:
            row.rubric = default_rubric(list(spec.subtasks))
        names.append(spec.name)
    db.flush()
    return names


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
