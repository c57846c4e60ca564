"""Migration 0004 on both databases: tokens of users deactivated before it stay dead."""

from __future__ import annotations

from sqlalchemy import create_engine, text

from backend import migrate


def test_tokens_of_already_deactivated_users_are_revoked_by_the_upgrade(
    any_database_url: str,
) -> None:
    migrate.upgrade(any_database_url, "0003")
    engine = create_engine(any_database_url)
    insert_user = text(
        'INSERT INTO "user" (id, username, display_name, password_hash, roles, is_active, '
        "created_at) VALUES (:id, :name, :name, 'x', '[]', :active, CURRENT_TIMESTAMP)"
    )
    insert_token = text(
        "INSERT INTO api_token (id, user_id, name, prefix, token_hash, created_at) "
        "VALUES (:id, :user, 't', 'dft_', :hash, CURRENT_TIMESTAMP)"
    )
    with engine.begin() as conn:
        conn.execute(insert_user, [{"id": 1, "name": "on", "active": True}])
        conn.execute(insert_user, [{"id": 2, "name": "off", "active": False}])
        conn.execute(insert_token, [{"id": 1, "user": 1, "hash": "a"}])
        conn.execute(insert_token, [{"id": 2, "user": 2, "hash": "b"}])
    migrate.upgrade(any_database_url, "0004")
    with engine.connect() as conn:
        rows = conn.execute(text("SELECT id, revoked_at, expires_at FROM api_token ORDER BY id"))
        revoked = {row.id: row.revoked_at is not None for row in rows}
    engine.dispose()
    assert revoked == {1: False, 2: True}
