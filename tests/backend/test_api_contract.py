"""The API keeps its OpenAPI contract: schemathesis calls every operation over HTTP.

Once with an admin's API token (every guard passes, so the handlers run) and once without
credentials; then the stateful phase as the admin, sequences of calls linked by the ids one
response hands the next. Each response must be no server error, and its status code, content type,
headers and body must be the documented ones; invalid input must be refused and a 405 must
list the methods the path serves. The run is bounded and repeatable (a few examples per
operation, deterministic generation, one worker) so it takes seconds, and the caller's own
token and account are kept out of reach (contract_hooks.py): the admin must not lock itself
out halfway. No operation is excluded; the WebSockets are not in the OpenAPI document.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
from sqlalchemy.orm import Session

from backend.auth import service as auth_service
from tests.factories import bearer, make_user, token_for
from tests.services import ApiServer

pytestmark = pytest.mark.slow
HOOKS = Path(__file__).with_name("contract_hooks.py")
CHECKS = (
    "not_a_server_error",
    "status_code_conformance",
    "content_type_conformance",
    "response_headers_conformance",
    "response_schema_conformance",
    "negative_data_rejection",
    "unsupported_method",
    "allow_header_conformance",
)


def _schemathesis(
    api: ApiServer, cwd: Path, *args: str, phases: str, examples: int, env: dict[str, str]
) -> None:
    """Run ``schemathesis run`` against the live API; fails with its report on any failure."""
    command = [
        sys.executable,
        "-m",
        "schemathesis.cli",
        "run",
        f"{api.url}/openapi.json",
        "--checks",
        ",".join(CHECKS),
        "--phases",
        phases,
        "--max-examples",
        str(examples),
        "--generation-deterministic",
        "--workers",
        "1",
        "--request-timeout",
        "10",
        "--no-color",
        *args,
    ]
    result = subprocess.run(
        command,
        cwd=cwd,
        env={**os.environ, "SCHEMATHESIS_HOOKS": str(HOOKS), **env},
        capture_output=True,
        text=True,
        timeout=240,
    )
    report = result.stdout + result.stderr
    assert result.returncode == 0, report[-20_000:]


def test_every_operation_as_admin(api: ApiServer, db: Session, tmp_path: Path) -> None:
    admin = make_user(db, "admin")
    token, own = auth_service.create_api_token(db, admin, "contract")
    db.commit()
    # Other accounts with tokens, so small generated ids also name rows that exist.
    for role in ("tutor", "labeler", "supervisor"):
        token_for(db, make_user(db, role))
    _schemathesis(
        api,
        tmp_path,
        "--header",
        f"Authorization: Bearer {token}",
        # coverage: each parameter's boundaries and wrong types; fuzzing: random examples.
        phases="examples,coverage,fuzzing",
        examples=10,
        env={"CONTRACT_OWN_TOKEN_ID": str(own.id), "CONTRACT_OWN_USER_ID": str(admin.id)},
    )
    # Still an admin at the end, so every call above ran as one (not as a revoked token).
    me = httpx.get(f"{api.url}/api/auth/me", headers=bearer(token))
    assert me.status_code == 200 and "admin" in me.json()["roles"], me.text


def test_sequences_of_operations_linked_by_their_ids_as_admin(
    api: ApiServer, db: Session, tmp_path: Path
) -> None:
    """The stateful phase: scenarios that feed one response's ids into the next call, over
    the links schemathesis infers from the document (a created row read, changed, deleted)."""
    admin = make_user(db, "admin")
    token, own = auth_service.create_api_token(db, admin, "contract stateful")
    db.commit()
    _schemathesis(
        api,
        tmp_path,
        "--header",
        f"Authorization: Bearer {token}",
        phases="stateful",
        examples=80,
        env={"CONTRACT_OWN_TOKEN_ID": str(own.id), "CONTRACT_OWN_USER_ID": str(admin.id)},
    )


def test_every_operation_without_credentials(api: ApiServer, tmp_path: Path) -> None:
    # Every guarded operation stops at the guard with 401 whatever the input, so a few
    # random examples each show that (the public ones ran in the admin pass too).
    _schemathesis(api, tmp_path, phases="fuzzing", examples=5, env={})
