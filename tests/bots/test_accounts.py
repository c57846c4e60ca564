"""Bot accounts: runs started together share them instead of crashing on the same name."""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from backend.auth import service as auth_service
from backend.auth.models import User
from bots.accounts import bot_password, ensure_bot_users

SECRET = "s3cret-for-bots"


def test_bot_runs_started_together_all_get_the_same_accounts(
    database_url: str, db: Session
) -> None:
    runs = 2
    start_together = threading.Barrier(runs)

    def one_run() -> list[str]:
        start_together.wait()
        return ensure_bot_users(database_url, SECRET, 2)

    with ThreadPoolExecutor(max_workers=runs) as pool:
        results = [f.result() for f in [pool.submit(one_run) for _ in range(runs)]]
    assert results == [["bot-000", "bot-001"]] * runs
    count = db.scalar(select(func.count()).select_from(User).where(User.username.like("bot-%")))
    assert count == 2
    for name in results[0]:
        assert auth_service.authenticate(db, name, bot_password(SECRET, name)) is not None
