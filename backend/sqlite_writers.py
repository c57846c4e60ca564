"""SQLite writers of one process take turns, in the order they arrive.

SQLite lets one connection at a time write to a database file. A connection that finds the
file write-locked does not queue: its busy handler sleeps (up to 100 ms at a time) and
tries again until the busy timeout, then fails with "database is locked". Under a steady
stream of writes the lock is taken again in the gaps by writers that came later, so an
early one can be passed over until its timeout runs out, though every transaction is short.

So every connection made by ``backend.db.make_engine`` takes a turn first: a per-file,
per-process lock, handed from one writer to the next in first-come order, taken right
before the statement that starts its write transaction and given back once that
transaction ends (commit, rollback or close). Reads never take it. SQLite's busy handler
then only waits for writers of other processes (workers, the command line).
"""

from __future__ import annotations

import os
import re
import sqlite3
import threading
import weakref
from collections import deque
from typing import Any, cast

# Statements that start (or are) a write; a WITH statement is one when it ends in DML.
_WRITE_KEYWORDS = frozenset(
    {"INSERT", "UPDATE", "DELETE", "REPLACE", "CREATE", "DROP", "ALTER", "REINDEX", "SAVEPOINT"}
)
_FIRST_WORDS = re.compile(r"\s*(?:(?:--[^\n]*(?:\n|$)|/\*.*?\*/)\s*)*(\w+)(?:\s+(\w+))?", re.S)
_DML = re.compile(r"\b(?:INSERT|UPDATE|DELETE|REPLACE)\b", re.I)


def starts_write(sql: str) -> bool:
    """Whether ``sql`` writes (or, as BEGIN IMMEDIATE/EXCLUSIVE and SAVEPOINT, opens a
    transaction meant to)."""
    match = _FIRST_WORDS.match(sql)
    if match is None:
        return False
    first, second = match.group(1).upper(), (match.group(2) or "").upper()
    if first in _WRITE_KEYWORDS:
        return True
    if first == "BEGIN":
        return second in ("IMMEDIATE", "EXCLUSIVE")
    return first == "WITH" and _DML.search(sql) is not None


class TurnLock:
    """A lock handed to its waiters in the order they asked for it; nobody jumps the queue."""

    def __init__(self) -> None:
        self._mutex = threading.Lock()
        self._held = False
        self._waiting: deque[threading.Lock] = deque()

    def acquire(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` [s] for the turn; returns whether it was given."""
        with self._mutex:
            if not self._held:
                self._held = True
                return True
            baton = threading.Lock()
            baton.acquire()
            self._waiting.append(baton)
        if baton.acquire(timeout=timeout_s):
            return True
        with self._mutex:
            if baton in self._waiting:
                self._waiting.remove(baton)
                return False
        return True  # handed over just as the wait ended: the turn is ours

    def release(self) -> None:
        """End the turn; the longest waiter, if any, has it now."""
        with self._mutex:
            if self._waiting:
                self._waiting.popleft().release()
            else:
                self._held = False


_locks: dict[str, TurnLock] = {}
_locks_guard = threading.Lock()


def _forget_locks() -> None:
    # A forked child has none of its parent's transactions; it must not wait for them.
    global _locks, _locks_guard
    _locks, _locks_guard = {}, threading.Lock()


os.register_at_fork(after_in_child=_forget_locks)


def turn_lock(database: str) -> TurnLock | None:
    """The process's turn lock of a database file (None for an in-memory database)."""
    if database in ("", ":memory:") or "mode=memory" in database:
        return None
    key = os.path.realpath(database.removeprefix("file:").split("?", 1)[0])
    with _locks_guard:
        return _locks.setdefault(key, TurnLock())


class _Turn:
    """One connection's hold on its file's turn lock."""

    def __init__(self, lock: TurnLock | None, timeout_s: float) -> None:
        self.lock = lock
        self.timeout_s = timeout_s
        self.held = False

    def take(self) -> None:
        if self.held or self.lock is None:
            return
        if not self.lock.acquire(self.timeout_s):
            raise sqlite3.OperationalError(
                f"database is locked: other writers of this process held it for "
                f"{self.timeout_s:g} s"
            )
        self.held = True

    def give_back(self) -> None:
        if self.held and self.lock is not None:
            self.held = False
            self.lock.release()


class WriterCursor(sqlite3.Cursor):
    """Takes its connection's turn before a write; gives it back after a write outside any
    transaction (autocommit, DDL)."""

    def execute(self, sql: str, parameters: Any = (), /) -> WriterCursor:
        connection = cast(TurnTakingConnection, self.connection)
        if starts_write(sql):
            connection.turn.take()
        try:
            super().execute(sql, parameters)
        finally:
            connection.after_statement()
        return self

    def executemany(self, sql: str, seq_of_parameters: Any, /) -> WriterCursor:
        connection = cast(TurnTakingConnection, self.connection)
        if starts_write(sql):
            connection.turn.take()
        try:
            super().executemany(sql, seq_of_parameters)
        finally:
            connection.after_statement()
        return self

    def executescript(self, sql_script: str, /) -> WriterCursor:
        connection = cast(TurnTakingConnection, self.connection)
        connection.turn.take()
        try:
            super().executescript(sql_script)
        finally:
            connection.after_statement()
        return self


class TurnTakingConnection(sqlite3.Connection):
    """A pysqlite connection whose write transactions take turns with the process's others
    on the same file (``sqlite3.connect(..., factory=TurnTakingConnection)``); it waits for
    a turn as long as its busy ``timeout`` [s]."""

    def __init__(self, database: str, *args: Any, **kwargs: Any) -> None:
        super().__init__(database, *args, **kwargs)
        timeout_s = float(kwargs.get("timeout", args[0] if args else 5.0))
        self.turn = _Turn(turn_lock(str(database)), timeout_s)
        # A connection dropped without commit, rollback or close still ends its turn.
        weakref.finalize(self, self.turn.give_back)

    def cursor(self, factory: Any = None) -> Any:
        return super().cursor(factory or WriterCursor)

    # The shortcuts of sqlite3.Connection make their cursor without ``cursor()``.
    def execute(self, sql: str, parameters: Any = (), /) -> WriterCursor:
        return self.cursor().execute(sql, parameters)  # type: ignore[no-any-return]

    def executemany(self, sql: str, seq_of_parameters: Any, /) -> WriterCursor:
        return self.cursor().executemany(sql, seq_of_parameters)  # type: ignore[no-any-return]

    def executescript(self, sql_script: str, /) -> WriterCursor:
        return self.cursor().executescript(sql_script)  # type: ignore[no-any-return]

    def after_statement(self) -> None:
        """Give the turn back once no transaction is open (a closed connection has none)."""
        try:
            open_transaction = self.in_transaction
        except sqlite3.ProgrammingError:
            open_transaction = False
        if not open_transaction:
            self.turn.give_back()

    def commit(self) -> None:
        try:
            super().commit()
        finally:
            self.after_statement()

    def rollback(self) -> None:
        try:
            super().rollback()
        finally:
            self.after_statement()

    def close(self) -> None:
        try:
            super().close()
        finally:
            self.turn.give_back()
