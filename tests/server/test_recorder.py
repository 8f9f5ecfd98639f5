"""Batched writes: what was queued is committed by a flush, and a repeated batch is harmless."""

from __future__ import annotations

import asyncio
import json

import pytest
from sqlalchemy import func, select

from server import migrate
from server.db import Database
from server.metrics import Metrics
from server.models import Round, Step
from server.recorder import Recorder


def _step(round_id: int, timestep: int) -> dict:
    return {"round_id": round_id, "timestep": timestep, "state": {"timestep": timestep}, "action_0": 4,
            "action_1": 5, "reward_0": 0.0, "reward_1": 20.0, "events": [[0, 0, 0], [0, 0, 1]], "score": 20.0,
            "server_time": 0.0, "lateness_ms": 0.5, "human_seq": None, "human_client_time": None,
            "human_received_at": None}


def _database_with_a_round(url: str) -> tuple[Database, int]:
    """A migrated database holding one round, and the round's id."""
    db = Database(url=url)
    migrate.upgrade(db.engine)
    round_id = db.write_sync(lambda s: (s.add(r := Round(layout="cramped_room", agent_name="stay",
                                                          agent_algorithm="scripted", human_seat=0, seed=0,
                                                          tick_ms=150.0, round_steps=3, rules="paper")),
                                         s.flush(), r.id)[2])
    return db, round_id


def _flush_twice(url: str) -> tuple[int, int]:
    db, round_id = _database_with_a_round(url)
    metrics = Metrics()

    async def scenario() -> None:
        recorder = Recorder(db=db, metrics=metrics, interval_s=1.0)
        for t in range(3):
            recorder.step(_step(round_id, t))
        assert await recorder.flush()
        # The same rows again, as after a commit whose acknowledgement was lost, plus a new event.
        for t in range(3):
            recorder.step(_step(round_id, t))
        recorder.event(round_id=round_id, kind="connected")
        assert await recorder.flush()
        assert recorder.backlog == 0

    asyncio.run(scenario())
    with db.sessions() as session:
        count = session.scalar(select(func.count()).select_from(Step).where(Step.round_id == round_id))
    db.close()
    return int(count or 0), metrics.write_failures


def test_a_batch_written_twice_leaves_each_step_once_on_sqlite(sqlite_url):
    assert _flush_twice(sqlite_url) == (3, 0)


@pytest.mark.postgres
def test_a_batch_written_twice_leaves_each_step_once_on_postgres(postgres_url):
    assert _flush_twice(postgres_url) == (3, 0)


def test_a_failed_flush_keeps_the_rows_for_the_next_try(sqlite_url):
    db = Database(url=sqlite_url)  # not migrated yet: the first flush fails on the missing table
    metrics = Metrics()

    async def scenario() -> tuple[bool, int, bool]:
        recorder = Recorder(db=db, metrics=metrics, interval_s=1.0)
        recorder.step(_step(1, 0))
        failed = await recorder.flush()
        backlog = recorder.backlog
        migrate.upgrade(db.engine)
        db.write_sync(lambda s: s.add(Round(id=1, layout="cramped_room", agent_name="stay",
                                            agent_algorithm="scripted", human_seat=0, seed=0, tick_ms=150.0,
                                            round_steps=1, rules="paper")))
        return failed, backlog, await recorder.flush()

    assert asyncio.run(scenario()) == (False, 1, True)
    assert metrics.write_failures == 1
    db.close()


def test_a_flush_returns_while_games_keep_queueing_steps_and_commits_the_round_end_after_its_steps(sqlite_url):
    """A step arrives during every write (many games ticking): the flush a round end awaits must still
    return, having committed what was queued before it, the end with its steps."""
    db, round_id = _database_with_a_round(sqlite_url)
    recorder = Recorder(db=db, metrics=Metrics(), interval_s=1.0, batch_rows=2)
    write = db.write
    ticks = iter(range(5, 10_000))

    async def write_while_a_game_ticks(fn):
        recorder.step(_step(round_id, next(ticks)))  # queued while this transaction is written
        return await write(fn)

    db.write = write_while_a_game_ticks  # type: ignore[method-assign]
    ended: list[int] = []

    def end_round(session) -> None:  # what a round end records: it must see all of its steps
        ended.append(int(session.scalar(select(func.count()).select_from(Step).where(Step.round_id == round_id))))

    async def scenario() -> bool:
        for t in range(5):
            recorder.step(_step(round_id, t))
        recorder.update(end_round)
        return await asyncio.wait_for(recorder.flush(), timeout=30)  # the old flush never returned

    assert asyncio.run(scenario())
    assert ended == [5]  # 5 steps due, in batches of 2: the end went with the third batch, not before
    assert recorder.backlog == 3  # the steps queued during those three writes wait for the next flush
    db.close()


def _refused_row_scenario(url: str, tmp_path) -> None:
    db, round_id = _database_with_a_round(url)
    metrics = Metrics()
    rejected = tmp_path / "rejected.jsonl"
    ended: list[int] = []

    def end_round(session) -> None:
        ended.append(int(session.scalar(select(func.count()).select_from(Step).where(Step.round_id == round_id))))

    async def scenario() -> tuple[bool, bool]:
        recorder = Recorder(db=db, metrics=metrics, interval_s=1.0, rejected_file=rejected)
        for t in range(250):  # more than one salvage part
            recorder.step(_step(round_id, t))
            if t == 120:
                recorder.step(_step(round_id + 99, 0))  # a round that does not exist: a foreign-key violation
        recorder.event(round_id=round_id, kind="connected")
        recorder.update(end_round)
        first = await recorder.flush()
        recorder.step(_step(round_id, 250))  # later writes are not blocked by it
        return first, await recorder.flush()

    assert asyncio.run(scenario()) == (True, True)
    with db.sessions() as session:
        count = session.scalar(select(func.count()).select_from(Step).where(Step.round_id == round_id))
    db.close()
    assert count == 251 and ended == [250]  # every good row, and the round's end after its steps
    assert metrics.rows_rejected == 1 and metrics.write_failures == 0
    [line] = rejected.read_text().splitlines()
    kept = json.loads(line)
    assert kept["kind"] == "step" and kept["row"]["round_id"] == round_id + 99
    assert "FOREIGN KEY" in kept["error"].upper()


def test_a_row_the_database_refuses_for_its_content_is_set_aside_and_the_rest_commit_on_sqlite(sqlite_url, tmp_path):
    _refused_row_scenario(sqlite_url, tmp_path)


@pytest.mark.postgres
def test_a_row_the_database_refuses_for_its_content_is_set_aside_and_the_rest_commit_on_postgres(postgres_url,
                                                                                                 tmp_path):
    _refused_row_scenario(postgres_url, tmp_path)


def test_an_outage_while_a_refused_batch_is_written_in_parts_keeps_the_unwritten_rows_in_order(sqlite_url, tmp_path):
    from sqlalchemy.exc import OperationalError

    db, round_id = _database_with_a_round(sqlite_url)
    metrics = Metrics()
    recorder = Recorder(db=db, metrics=metrics, interval_s=1.0, rejected_file=tmp_path / "rejected.jsonl")
    write, calls = db.write, [0]

    async def write_with_an_outage(fn):
        calls[0] += 1
        if calls[0] == 3:  # the whole batch, its first part, then the database goes away
            raise OperationalError("INSERT", {}, Exception("server closed the connection"))
        return await write(fn)

    db.write = write_with_an_outage  # type: ignore[method-assign]

    async def scenario() -> tuple[bool, int, bool]:
        for t in range(250):
            recorder.step(_step(round_id, t))
        recorder.step(_step(round_id + 99, 0))  # refused for its content, in the last part
        failed = await recorder.flush()
        backlog = recorder.backlog
        return failed, backlog, await recorder.flush()

    assert asyncio.run(scenario()) == (False, 151, True)  # parts 2 and 3 (100 + 50 + the bad one) were kept
    with db.sessions() as session:
        timesteps = session.scalars(select(Step.timestep).where(Step.round_id == round_id)
                                    .order_by(Step.timestep)).all()
    db.close()
    assert timesteps == list(range(250)) and metrics.rows_rejected == 1 and metrics.write_failures == 1


def _commit_whose_answer_is_lost(url: str) -> tuple[int, int, int]:
    from sqlalchemy.exc import OperationalError

    from server.models import GameEvent

    db, round_id = _database_with_a_round(url)
    metrics = Metrics()
    recorder = Recorder(db=db, metrics=metrics, interval_s=1.0)
    write, calls = db.write, [0]

    async def commit_then_lose_the_answer(fn):
        calls[0] += 1
        result = await write(fn)
        if calls[0] == 1:
            raise OperationalError("COMMIT", {}, Exception("server closed the connection unexpectedly"))
        return result

    db.write = commit_then_lose_the_answer  # type: ignore[method-assign]

    async def scenario() -> tuple[bool, bool]:
        for t in range(3):
            recorder.step(_step(round_id, t))
        recorder.event(round_id=round_id, kind="connected")
        recorder.event(round_id=round_id, kind="action_dropped", timestep=1, detail={"seq": 4})
        return await recorder.flush(), await recorder.flush()  # the retry writes the same rows again

    assert asyncio.run(scenario()) == (False, True)
    with db.sessions() as session:
        steps = session.scalar(select(func.count()).select_from(Step).where(Step.round_id == round_id))
        events = session.scalar(select(func.count()).select_from(GameEvent).where(GameEvent.round_id == round_id))
    db.close()
    return int(steps or 0), int(events or 0), metrics.write_failures


def test_a_write_retried_after_its_commit_answer_was_lost_stores_each_step_and_event_once_on_sqlite(sqlite_url):
    assert _commit_whose_answer_is_lost(sqlite_url) == (3, 2, 1)


@pytest.mark.postgres
def test_a_write_retried_after_its_commit_answer_was_lost_stores_each_step_and_event_once_on_postgres(postgres_url):
    assert _commit_whose_answer_is_lost(postgres_url) == (3, 2, 1)
