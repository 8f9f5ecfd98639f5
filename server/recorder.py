"""Batched writes of steps, events and round updates: one transaction per flush.

Games only append to in-memory lists; a background task flushes them at least every
``interval_s`` (and a round end flushes before telling the client), so a crash loses at most
the last interval and a clean end loses nothing. A failed flush keeps everything and retries
(backing off to every 2 s while the database is away): nothing is dropped silently, and
``backlog`` lets games stop before memory runs away. A backlog is written in transactions of
at most ``batch_rows`` steps, oldest first; a round's end is committed with its last steps.
Steps (by round and timestep) and events (by a key drawn when queued) are inserted skipping rows
already stored, so a write retried after a commit whose answer was lost stores nothing twice.

A batch the database refuses for its content (a constraint, a value it cannot store) rather than
for an outage is written again in parts, so that one bad row cannot block every later write: the
rows it refuses on their own go to ``rejected_file`` (one JSON object a line, with the error) and
are counted in ``rows_rejected``; the rest are committed.
"""

from __future__ import annotations

import asyncio
import functools
import json
import logging
import secrets
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sqlalchemy import exc as sa_exc
from sqlalchemy import insert
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session

from server.db import Database
from server.metrics import Metrics
from server.models import GameEvent, Step

log = logging.getLogger(__name__)
RoundUpdate = Callable[[Session], None]
Item = tuple[str, Any]  # ("step" | "event", row) or ("update", fn), in the order a transaction writes them
SALVAGE_PART = 100  # rows per transaction when a refused batch is written again in parts


def is_outage(error: BaseException) -> bool:
    """The database is away or busy (retry the same rows later), as opposed to refusing their content."""
    outage = (sa_exc.OperationalError, sa_exc.InterfaceError, sa_exc.DisconnectionError, sa_exc.TimeoutError, OSError)
    return isinstance(error, outage) or (isinstance(error, sa_exc.DBAPIError) and error.connection_invalidated)


class Recorder:
    def __init__(self, *, db: Database, metrics: Metrics, interval_s: float, batch_rows: int = 5000,
                 rejected_file: Path = Path("rejected_rows.jsonl")) -> None:
        self._db = db
        self.rejected_file = rejected_file
        self._metrics = metrics
        self.interval_s = interval_s
        self.batch_rows = batch_rows
        self._steps: list[dict[str, Any]] = []
        self._events: list[dict[str, Any]] = []
        self._updates: list[RoundUpdate] = []
        self._in_flight = 0  # step rows in the transaction being written now
        self._failing_since: float | None = None  # monotonic time of the first failure of an outage
        self._lock = asyncio.Lock()
        self._task: asyncio.Task[None] | None = None

    @property
    def backlog(self) -> int:
        """Step rows not yet committed (queued, or in the transaction being written)."""
        return len(self._steps) + self._in_flight

    @property
    def failing(self) -> bool:
        """The last write failed (the database is away); cleared by the next one that succeeds."""
        return self._failing_since is not None

    def step(self, row: dict[str, Any]) -> None:
        self._steps.append(row)

    def event(self, *, round_id: int | None, kind: str, timestep: int | None = None,
              detail: dict[str, Any] | None = None) -> None:
        self._events.append({"round_id": round_id, "kind": kind, "timestep": timestep,
                             "server_time": time.time(), "detail": detail or {}, "event_key": secrets.token_hex(16)})

    def update(self, fn: RoundUpdate) -> None:
        """Run ``fn(session)`` after the rows queued before it, in the same transaction."""
        self._updates.append(fn)

    def start(self) -> None:
        self._task = asyncio.create_task(self._run(), name="recorder")

    async def stop(self) -> None:
        """Stop the periodic flush and write what is left (retrying a few times)."""
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)
            self._task = None
        await self.flush_until_done(attempts=5)

    async def _run(self) -> None:
        pause = self.interval_s
        while True:
            await asyncio.sleep(pause)
            ok = await self.flush()
            # While the database is away, retry less and less often (up to 2 s): each attempt
            # costs a connection try (or a wait on a lock).
            pause = self.interval_s if ok else min(2.0, pause * 2)

    async def flush(self) -> bool:
        """Commit what was queued when it was called, at most ``batch_rows`` steps per transaction; False
        (everything not committed kept, in order, for the next try) on failure.

        Rows queued while it writes wait for the next flush: under a steady stream of steps, a flush
        that also chased those would never return, and a round end awaiting it would never be sent.
        """
        async with self._lock:
            steps_due, updates_due = len(self._steps), len(self._updates)
            if not (steps_due or updates_due or self._events):
                return True
            while True:
                take = min(steps_due, self.batch_rows)
                last = take == steps_due
                steps, self._steps = self._steps[:take], self._steps[take:]
                events, self._events = self._events, []
                # A round's update (its end) must not commit before its steps: it goes with the last batch.
                updates: list[RoundUpdate] = []
                if last:
                    updates, self._updates = self._updates[:updates_due], self._updates[updates_due:]
                self._in_flight = len(steps)
                started = time.perf_counter()
                try:
                    left = await self._write_or_salvage(steps, events, updates)
                finally:
                    self._in_flight = 0
                if left is not None:  # the database is down or busy: keep the rest, retry later
                    kept_steps, kept_events, kept_updates = _split(left)
                    self._steps = kept_steps + self._steps
                    self._events = kept_events + self._events
                    self._updates = kept_updates + self._updates
                    return False
                self._metrics.wrote(rows=len(steps), seconds=time.perf_counter() - started)
                if self._failing_since is not None:
                    log.warning("the database is writable again after %.1f s; %d steps still queued",
                                time.monotonic() - self._failing_since, len(self._steps))
                    self._failing_since = None
                if last:
                    return True
                steps_due -= take

    async def _write_or_salvage(self, steps: list[dict[str, Any]], events: list[dict[str, Any]],
                                updates: list[RoundUpdate]) -> list[Item] | None:
        """Write the rows in one transaction; None when every one is committed or rejected, else (an outage)
        the ones not written, in order.

        A batch refused for its content is written again in parts of ``SALVAGE_PART``, and a refused part
        item by item; an item refused on its own is rejected (``_reject``), so the rest still commit.
        """
        items: list[Item] = []
        try:
            await self._write_rows(steps, events, updates)
            return None
        except Exception as exc:
            items = _items(steps, events, updates)
            if is_outage(exc):
                self._outage(exc, len(items))
                return items
            log.error("the database refused a batch of %d rows for its content; writing it in parts: %s",
                      len(items), exc)
        parts = [items[i:i + SALVAGE_PART] for i in range(0, len(items), SALVAGE_PART)]
        for p, part in enumerate(parts):
            if len(parts) > 1:  # (a batch of one part was refused whole already)
                try:
                    await self._write_rows(*_split(part))
                    continue  # this part goes through whole
                except Exception as exc:
                    if is_outage(exc):
                        self._outage(exc, len(items))
                        return [item for later in parts[p:] for item in later]
            for i, item in enumerate(part):
                try:
                    await self._write_rows(*_split([item]))
                except Exception as exc:
                    if is_outage(exc):
                        self._outage(exc, len(items))
                        return part[i:] + [item for later in parts[p + 1:] for item in later]
                    self._reject(item, exc)
        return None

    def _outage(self, error: BaseException, rows: int) -> None:
        self._metrics.write_failures += 1
        if self._failing_since is None:
            self._failing_since = time.monotonic()
            log.error("the database refused a write (%d rows kept, %d steps queued besides, retrying): %s",
                      rows, len(self._steps), error)
        else:
            log.debug("write still failing (%d steps kept): %s", len(self._steps) + rows, error)

    async def _write_rows(self, steps: list[dict[str, Any]], events: list[dict[str, Any]],
                          updates: list[RoundUpdate]) -> None:
        await self._db.write(functools.partial(_write, steps=steps, events=events, updates=updates))

    def _reject(self, item: Item, error: BaseException) -> None:
        kind, row = item
        self._metrics.rows_rejected += 1
        if kind == "update":
            log.error("the database refused a round update %r: %s", row, error)
            return
        log.error("the database refused a %s row (kept in %s): %s", kind, self.rejected_file, error)
        with self.rejected_file.open("a", encoding="utf-8") as f:
            f.write(json.dumps({"kind": kind, "row": row, "error": str(error)[:2000]}, default=repr) + "\n")

    async def flush_until_done(self, *, attempts: int, pause_s: float = 0.5) -> bool:
        for attempt in range(attempts):
            if await self.flush():
                return True
            if attempt + 1 < attempts:
                await asyncio.sleep(pause_s)
        return False


def _insert_skipping_stored(dialect: str, model: Any, key: list[str]) -> Any:
    """INSERT that skips rows already there (by ``key``): a retry after a commit whose answer was lost
    (the connection dropped) must neither fail on the key forever nor store a row twice."""
    if dialect == "postgresql":
        return postgresql.insert(model).on_conflict_do_nothing(index_elements=key)
    if dialect == "sqlite":
        return sqlite.insert(model).on_conflict_do_nothing(index_elements=key)
    return insert(model)


def _items(steps: list[dict[str, Any]], events: list[dict[str, Any]], updates: list[RoundUpdate]) -> list[Item]:
    return [*(("step", r) for r in steps), *(("event", e) for e in events), *(("update", u) for u in updates)]


def _split(items: list[Item]) -> tuple[list[dict[str, Any]], list[dict[str, Any]], list[RoundUpdate]]:
    return ([r for k, r in items if k == "step"], [r for k, r in items if k == "event"],
            [r for k, r in items if k == "update"])


def _write(session: Session, *, steps: list[dict[str, Any]], events: list[dict[str, Any]],
           updates: list[RoundUpdate]) -> None:
    dialect = session.get_bind().dialect.name
    if steps:
        session.execute(_insert_skipping_stored(dialect, Step, ["round_id", "timestep"]), steps)
    if events:
        session.execute(_insert_skipping_stored(dialect, GameEvent, ["event_key"]), events)
    for fn in updates:
        fn(session)
