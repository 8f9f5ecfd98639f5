"""The game loop, driven directly (no websocket): seats, the agent's inputs, failures, shutdown."""

from __future__ import annotations

import asyncio
import datetime as dt
import time
from pathlib import Path

import pytest

from agents.overcooked.engine import State
from agents.overcooked.layouts import Layout
from agents.policy import Policy, PolicyInfo, PolicySession
from server import migrate
from server.config import Settings
from server.db import Database
from server.game import GameSession
from server.manager import GameManager, recover_unfinished_rounds
from server.metrics import Metrics
from server.models import Round, Step
from server.outbox import Outbox
from server.protocol import ActionMessage, ReadyMessage, RoundEndMessage, StateMessage
from server.recorder import Recorder
from server.registry import AgentRegistry
from tests.server.utils import FakePolicy, Recorded


class _Failing(PolicySession):
    def __init__(self, fail_at: int) -> None:
        self.calls = 0
        self.fail_at = fail_at

    def act(self, state: State, partner_last_action: int | None) -> int:
        self.calls += 1
        if self.calls > self.fail_at:
            raise RuntimeError("the network produced NaNs")
        return 4


class FailingPolicy(Policy):
    def __init__(self) -> None:
        self.info = PolicyInfo(name="failing", algorithm="fake", layout=None)

    def session(self, *, layout: Layout, seat: int, seed: int = 0) -> PolicySession:
        return _Failing(fail_at=10)


class Harness:
    """A manager on a fresh SQLite file, with the agents the tests need."""

    def __init__(self, url: str, **settings: object) -> None:
        values: dict[str, object] = {"database_url": url, "tick_ms": 5.0, "round_steps": 60,
                                     "flush_interval_s": 0.05, "checkpoint_dir": Path("/nonexistent"), **settings}
        self.settings = Settings(**values)  # type: ignore[arg-type]
        self.db = Database(url=url)
        migrate.upgrade(self.db.engine)
        self.registry = AgentRegistry()
        self.fake = FakePolicy()
        self.registry.add(self.fake)
        self.registry.add(FailingPolicy())
        self.metrics = Metrics()

    async def __aenter__(self) -> GameManager:
        self.recorder = Recorder(db=self.db, metrics=self.metrics, interval_s=self.settings.flush_interval_s)
        self.recorder.start()
        self.manager = GameManager(settings=self.settings, registry=self.registry, db=self.db,
                                   recorder=self.recorder, metrics=self.metrics)
        return self.manager

    async def __aexit__(self, *exc: object) -> None:
        await self.manager.shutdown()
        await self.recorder.stop()
        self.db.close()


async def _create(manager: GameManager, *, agent: str, human_seat: int) -> GameSession:
    return await manager.create(layout="cramped_room", agent=agent, human_seat=human_seat, seed=3, rules="paper",
                                tick_ms=None, round_steps=None, participant_id=None, agent_label="Agent A",
                                colours=None, meta={"block": 1})


async def _drain(outbox: Outbox) -> list:
    messages = []
    while (message := await outbox.get()) is not None:
        messages.append(message)
    return messages


def test_the_human_plays_seat_one_and_the_agent_sees_each_human_action_one_step_later(sqlite_url):
    harness = Harness(sqlite_url)

    async def scenario() -> tuple[int, list]:
        async with harness as manager:
            game = await _create(manager, agent="fake", human_seat=1)
            outbox = Outbox(capacity=1000)
            start = game.attach(outbox)
            assert start.seat == 1 and start.agent_label == "Agent A"
            game.handle(ReadyMessage(), received_at=0.0)
            for seq in range(40):  # one press every tick or so, human actions 0..3 in turn
                game.handle(ActionMessage(seq=seq, action=seq % 4, client_time=0.0), received_at=0.0)
                await asyncio.sleep(0.005)
            return game.round_id, await _drain(outbox)

    round_id, messages = asyncio.run(scenario())
    assert isinstance(messages[-1], RoundEndMessage) and messages[-1].reason == "completed"
    recorded = Recorded(sqlite_url, round_id)
    assert len(recorded.steps) == 60 and recorded.round.human_seat == 1
    assert recorded.round.meta == {"block": 1}
    session = harness.fake.sessions[-1]
    assert [t for t, _ in session.seen] == list(range(60))
    # The agent (seat 0) got the human's previous action, and its own actions are what it chose.
    assert session.seen[0][1] is None
    assert [p for _, p in session.seen[1:]] == [s.action_1 for s in recorded.steps[:-1]]
    assert [s.action_0 for s in recorded.steps] == [2 if i % 2 == 0 else 5 for i in range(60)]
    states = [m for m in messages if isinstance(m, StateMessage)]
    assert [m.actions for m in states] == [[s.action_0, s.action_1] for s in recorded.steps]
    assert harness.metrics.inference_ms  # the fake policy ran on the inference pool and was timed


def test_an_agent_that_raises_ends_the_round_as_error_and_keeps_the_steps(sqlite_url):
    harness = Harness(sqlite_url)

    async def scenario() -> int:
        async with harness as manager:
            game = await _create(manager, agent="failing", human_seat=0)
            outbox = Outbox(capacity=1000)
            game.attach(outbox)
            game.handle(ReadyMessage(), received_at=0.0)
            messages = await _drain(outbox)
            assert messages[-1].reason == "error"
            return game.round_id

    recorded = Recorded(sqlite_url, asyncio.run(scenario()))
    assert recorded.round.status == "error" and "NaNs" in (recorded.round.end_detail or "")
    assert len(recorded.steps) == recorded.round.steps_played == 10


def test_shutting_the_server_down_mid_round_records_it_as_interrupted(sqlite_url):
    harness = Harness(sqlite_url, round_steps=10_000)

    async def scenario() -> int:
        async with harness as manager:
            game = await _create(manager, agent="random", human_seat=0)
            game.attach(Outbox(capacity=10_000))
            game.handle(ReadyMessage(), received_at=0.0)
            await asyncio.sleep(0.2)
            return game.round_id
        # leaving the block is the server's shutdown

    recorded = Recorded(sqlite_url, asyncio.run(scenario()))
    assert recorded.round.status == "interrupted"
    assert 0 < recorded.round.steps_played == len(recorded.steps)


def test_rounds_a_crashed_process_left_running_are_marked_interrupted_at_start_up(sqlite_url):
    db = Database(url=sqlite_url)
    migrate.upgrade(db.engine)

    def seed(session) -> int:
        row = Round(layout="cramped_room", agent_name="random", agent_algorithm="scripted", human_seat=0, seed=0,
                    tick_ms=150.0, round_steps=400, rules="paper", status="running")
        session.add(row)
        session.flush()
        for t in range(3):
            session.add(Step(round_id=row.id, timestep=t, state={}, action_0=4, action_1=4, reward_0=0.0,
                             reward_1=0.0, events=[[0, 0, 0], [0, 0, 0]], score=0.0,
                             server_time=1_800_000_000.0 + t, lateness_ms=0.0))
        return row.id

    round_id = db.write_sync(seed)
    assert recover_unfinished_rounds(db) == 1
    db.close()
    recorded = Recorded(sqlite_url, round_id)
    assert (recorded.round.status, recorded.round.steps_played) == ("interrupted", 3)
    # it ended at its last recorded step, not "still running" (an empty ended_at in the exports)
    assert recorded.round.ended_at.replace(tzinfo=dt.UTC).timestamp() == 1_800_000_002.0


class _Slow(PolicySession):
    def act(self, state: State, partner_last_action: int | None) -> int:
        time.sleep(0.3)  # far longer than a tick: a stalled network, a cold cache
        return 4


class SlowPolicy(Policy):
    def __init__(self) -> None:
        self.info = PolicyInfo(name="slow", algorithm="fake", layout=None)

    def session(self, *, layout: Layout, seat: int, seed: int = 0) -> PolicySession:
        return _Slow()


@pytest.mark.timing
def test_a_slow_agent_delays_only_its_own_game_not_the_others(sqlite_url):
    harness = Harness(sqlite_url)
    harness.registry.add(SlowPolicy())

    async def scenario() -> tuple[list[float], GameSession]:
        async with harness as manager:
            slow = await _create(manager, agent="slow", human_seat=0)
            slow.attach(Outbox(capacity=1000))
            slow.handle(ReadyMessage(), received_at=0.0)
            fast = await _create(manager, agent="random", human_seat=0)
            outbox = Outbox(capacity=1000)
            fast.attach(outbox)
            fast.handle(ReadyMessage(), received_at=0.0)
            arrivals = []
            while (message := await outbox.get()) is not None:
                if isinstance(message, StateMessage):
                    arrivals.append(time.perf_counter())
            return [b - a for a, b in zip(arrivals, arrivals[1:], strict=False)], slow

    gaps, slow = asyncio.run(scenario())
    assert len(gaps) == 59
    # Had the slow agent run on the event loop, every gap here would be at least 0.3 s.
    assert max(gaps) < 0.2, f"the fast game stalled for {max(gaps):.3f} s"
    assert slow.status.value == "interrupted" and slow.timestep < 10
