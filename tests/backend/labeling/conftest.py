"""People for the labeling tests: one account and API token per role, two labelers."""

from __future__ import annotations

from dataclasses import dataclass

import pytest
from sqlalchemy.orm import Session

from tests.factories import bearer, make_user, token_for


@dataclass(frozen=True)
class Person:
    id: int
    headers: dict[str, str]


@dataclass(frozen=True)
class Crew:
    admin: Person
    supervisor: Person
    tutor: Person
    labeler: Person
    other_labeler: Person


def _person(db: Session, role: str) -> Person:
    user = make_user(db, role)
    return Person(user.id, bearer(token_for(db, user)))


@pytest.fixture()
def crew(db: Session) -> Crew:
    return Crew(
        admin=_person(db, "admin"),
        supervisor=_person(db, "supervisor"),
        tutor=_person(db, "tutor"),
        labeler=_person(db, "labeler"),
        other_labeler=_person(db, "labeler"),
    )
