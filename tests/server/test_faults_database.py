"""The database goes away for a few seconds: games keep ticking, steps wait in memory and are all
written when it is back; a buffer that fills up ends the rounds cleanly, as storage_error."""

from __future__ import annotations

import asyncio
import json
import sqlite3
import time
from collections.abc import Callable
from pathlib import Path

import httpx
import pytest
from sqlalchemy import create_engine, text
from websockets.asyncio.client import connect

from tests.server.conftest import POSTGRES_ADMIN_URL
from tests.server.utils import Recorded, create_game, live_server, run, settings_for

TICK_MS = 10.0


async def _play(ws_url: str, *, outage_after: int, outage: Callable[[], None]) -> tuple[str, int, float]:
    """Play a round; after ``outage_after`` states run ``outage`` in a thread (it blocks while the
    database is away). Returns the round_end reason, its steps, and when round_end came (monotonic)."""
    async with connect(ws_url, max_size=2**24) as ws:
        await ws.recv()
        await ws.send(json.dumps({"type": "ready", "version": 1}))
        blocker: asyncio.Task[None] | None = None
        async for raw in ws:
            message = json.loads(raw)
            if message["type"] == "state" and message["timestep"] == outage_after:
                blocker = asyncio.create_task(asyncio.to_thread(outage))
            elif message["type"] == "round_end":
                ended = time.monotonic()
                if blocker is not None:
                    await blocker
                return message["reason"], message["steps_played"], ended
    raise AssertionError("the socket closed without round_end")


def _lock_sqlite(path: Path, *, seconds: float, held: list[float]) -> Callable[[], None]:
    def outage() -> None:
        conn = sqlite3.connect(path, timeout=10, isolation_level=None)
        try:
            conn.execute("BEGIN EXCLUSIVE")  # no other connection can write until COMMIT
            held.append(time.monotonic())
            time.sleep(seconds)
            held.append(time.monotonic())
            conn.execute("COMMIT")
        finally:
            conn.close()
    return outage


def _check_all_steps(url: str, game_id: int, *, status: str, steps: int) -> Recorded:
    recorded = Recorded(url, game_id)
    assert recorded.round.status == status
    assert recorded.round.steps_played == steps
    assert [s.timestep for s in recorded.steps] == list(range(steps))  # nothing dropped, nothing doubled
    return recorded


@pytest.mark.timing
def test_a_locked_sqlite_file_delays_writes_but_games_tick_on_and_lose_nothing(tmp_path):
    path = tmp_path / "study.db"
    url = f"sqlite:///{path}"
    held: list[float] = []
    with live_server(settings_for(url, tick_ms=TICK_MS, round_steps=400, flush_interval_s=0.1)) as base:
        games = [create_game(base) for _ in range(2)]

        async def both() -> list[tuple[str, int, float]]:
            ws = base.replace("http", "ws")
            return list(await asyncio.gather(
                _play(ws + games[0]["ws_path"], outage_after=50, outage=_lock_sqlite(path, seconds=2.0, held=held)),
                _play(ws + games[1]["ws_path"], outage_after=10**6, outage=lambda: None)))

        results = run(both())
        metrics = httpx.get(f"{base}/api/admin/metrics", auth=("admin", "secret"), timeout=5).json()
    assert [r[:2] for r in results] == [("completed", 400), ("completed", 400)]
    for game in games:
        recorded = _check_all_steps(url, game["id"], status="completed", steps=400)
        during = [s.lateness_ms for s in recorded.steps if held[0] <= _mono(s.server_time) <= held[1]]
        assert len(during) > 100  # the lock was held while these ticks were played ...
        # ... and kept ticking: a stall behind the lock would be 2000 ms. (The server shares this
        # test process, and the machine its two cores with other jobs: a few late ticks are theirs.)
        assert sorted(during)[int(0.9 * len(during))] < 5 * TICK_MS
        assert max(during) < 1000.0  # half the lock
    assert metrics["db_write_ms"]["max"] >= 1500  # a write really waited for the lock


def test_a_full_buffer_ends_the_round_as_storage_error_and_keeps_its_steps(tmp_path):
    path = tmp_path / "study.db"
    url = f"sqlite:///{path}"
    held: list[float] = []
    settings = settings_for(url, tick_ms=TICK_MS, round_steps=400, flush_interval_s=0.1, max_pending_rows=60)
    with live_server(settings) as base:
        game = create_game(base)
        reason, steps, ended = run(_play(base.replace("http", "ws") + game["ws_path"], outage_after=20,
                                         outage=_lock_sqlite(path, seconds=3.0, held=held)))
        # The client is told at once, while the database is still locked, not when it returns.
        assert reason == "storage_error"
        assert ended < held[1]
        deadline = time.monotonic() + 10
        while httpx.get(f"{base}/api/games/{game['id']}", timeout=5).json()["status"] == "running":
            assert time.monotonic() < deadline
            time.sleep(0.05)
    assert 60 <= steps < 400
    recorded = _check_all_steps(url, game["id"], status="storage_error", steps=steps)
    assert "steps behind (limit 60)" in (recorded.round.end_detail or "")


@pytest.mark.postgres
@pytest.mark.timing
def test_postgres_refusing_connections_for_seconds_loses_no_step(postgres_url):
    name = postgres_url.rsplit("/", 1)[1]
    admin = create_engine(POSTGRES_ADMIN_URL, isolation_level="AUTOCOMMIT")

    def outage() -> None:
        with admin.connect() as conn:
            conn.execute(text(f'ALTER DATABASE "{name}" ALLOW_CONNECTIONS false'))
            conn.execute(text("SELECT pg_terminate_backend(pid) FROM pg_stat_activity WHERE datname = :n"),
                         {"n": name})
            time.sleep(2.0)
            conn.execute(text(f'ALTER DATABASE "{name}" ALLOW_CONNECTIONS true'))

    try:
        with live_server(settings_for(postgres_url, tick_ms=TICK_MS, round_steps=400)) as base:
            game = create_game(base)
            reason, steps, _ = run(_play(base.replace("http", "ws") + game["ws_path"], outage_after=50,
                                         outage=outage))
            metrics = httpx.get(f"{base}/api/admin/metrics", auth=("admin", "secret"), timeout=5).json()
    finally:
        with admin.connect() as conn:
            conn.execute(text(f'ALTER DATABASE "{name}" ALLOW_CONNECTIONS true'))
        admin.dispose()
    assert (reason, steps) == ("completed", 400)
    assert metrics["write_failures"] >= 1  # the writes really failed, and were retried
    assert metrics["missed_ticks"] < 100  # a stall behind the outage would miss 200 (2 s of 10 ms ticks)
    _check_all_steps(postgres_url, game["id"], status="completed", steps=400)


def _mono(unix_time: float) -> float:
    """A step's server_time (unix seconds) on the monotonic clock the lock times were taken on."""
    return unix_time - time.time() + time.monotonic()
