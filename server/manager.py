"""The live games of this process: created from a request, found by id, stopped at shutdown."""

from __future__ import annotations

import asyncio
import datetime as dt
import logging
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from agents.overcooked.engine import STAY, Engine, RulesName
from agents.overcooked.layouts import load_layout
from agents.policy import ScriptedPolicy
from server.batcher import InferenceBatcher, can_batch
from server.config import Settings
from server.db import Database
from server.game import DEFAULT_COLOURS, GameSession
from server.metrics import Metrics
from server.models import Round, RoundStatus, Step
from server.recorder import Recorder
from server.registry import AgentRegistry

log = logging.getLogger(__name__)


class GameManager:
    def __init__(self, *, settings: Settings, registry: AgentRegistry, db: Database, recorder: Recorder,
                 metrics: Metrics) -> None:
        self.settings = settings
        self.registry = registry
        self.db = db
        self.recorder = recorder
        self.metrics = metrics
        self._games: dict[int, GameSession] = {}
        self._pool = ThreadPoolExecutor(max_workers=settings.inference_threads, thread_name_prefix="inference")
        self._batcher = (InferenceBatcher(self._pool, window_s=settings.inference_batch_ms / 1000.0,
                                          on_batch=lambda games, ms: metrics.inferred(games=games, ms=ms))
                         if settings.inference_batch_ms > 0 else None)

    def __len__(self) -> int:
        return len(self._games)

    def get(self, game_id: int) -> GameSession | None:
        return self._games.get(game_id)

    async def create(self, *, layout: str, agent: str, human_seat: int, seed: int, rules: RulesName,
                     tick_ms: float | None, round_steps: int | None, participant_id: int | None,
                     agent_label: str, colours: tuple[str, str] | None, meta: dict[str, Any],
                     on_end: Callable[[GameSession], None] | None = None) -> GameSession:
        """Record a new round and start its game (waiting for a client); ValueError/KeyError if unusable.

        ``on_end`` is called once the game has ended and its last steps are written (the study flow settles
        the participant's round there)."""
        policy = self.registry.get(agent)
        board = load_layout(layout)
        tick = self.settings.tick_ms if tick_ms is None else tick_ms
        steps = self.settings.round_steps if round_steps is None else round_steps
        policy.session(layout=board, seat=1 - human_seat, seed=seed)  # fail here, not in the game task
        info = policy.info

        def insert(session: Session) -> int:
            row = Round(participant_id=participant_id, layout=board.name, agent_name=info.name,
                        agent_algorithm=info.algorithm, agent_info={"layout": info.layout, **info.extra},
                        human_seat=human_seat, seed=seed, tick_ms=tick, round_steps=steps, rules=rules,
                        status=RoundStatus.CREATED.value, meta=meta)
            session.add(row)
            session.flush()
            return row.id

        try:
            round_id = await self.db.write(insert)
        except IntegrityError:
            raise ValueError(f"no participant {participant_id}") from None
        game = GameSession(
            round_id=round_id, layout=board, policy=policy, human_seat=human_seat, seed=seed,
            tick_s=tick / 1000.0, round_steps=steps, rules=rules, input_capacity=self.settings.input_buffer,
            ready_timeout_s=self.settings.ready_timeout_s, max_pending_rows=self.settings.max_pending_rows,
            agent_label=agent_label, colours=colours or DEFAULT_COLOURS, recorder=self.recorder,
            metrics=self.metrics, inference_pool=None if isinstance(policy, ScriptedPolicy) else self._pool,
            batcher=self._batcher if can_batch(policy) else None)
        def ended(finished: GameSession) -> None:
            self._forget(finished)
            if on_end is not None:
                on_end(finished)

        game.on_end = ended
        self._games[round_id] = game
        game.start()
        return game

    def _forget(self, game: GameSession) -> None:
        self._games.pop(game.round_id, None)

    async def shutdown(self) -> None:
        """Stop every live game (recorded as interrupted) and wait for their last writes."""
        games = list(self._games.values())
        for game in games:
            game.request_stop(RoundStatus.INTERRUPTED, "the server stopped")
        tasks = [g.task for g in games if g.task is not None]
        if tasks:
            _, pending = await asyncio.wait(tasks, timeout=10)
            for task in pending:
                task.cancel()
            await asyncio.gather(*pending, return_exceptions=True)
        self._pool.shutdown(wait=False, cancel_futures=True)


def warm_up_engine() -> float:
    """Step the engine once so numba loads (or compiles) its kernels now, not in the first game's
    first tick, where it stalled every live game for about a second. Returns the seconds taken."""
    started = time.perf_counter()
    board = load_layout("cramped_room")
    engine = Engine(board, horizon=2, auto_reset=False)
    engine.step(engine.reset(1), np.full((1, 2), STAY, dtype=np.int64))
    return time.perf_counter() - started


def warm_up_agents(registry: AgentRegistry) -> float:
    """One action from every checkpoint agent on its layout, so that torch's one-time set-up (about
    1.5 s on the first forward pass of the process) happens before any game, not in the first
    batch of live games' ticks. Returns the seconds taken."""
    started = time.perf_counter()
    for policy in registry:
        if isinstance(policy, ScriptedPolicy) or policy.info.layout is None:
            continue
        try:
            board = load_layout(policy.info.layout)
            policy.session(layout=board, seat=0, seed=0).act(Engine(board, horizon=2).reset(1), None)
        except Exception:  # its games will fail with the same error; the other agents still serve
            log.exception("agent %s failed its warm-up action", policy.info.name)
    return time.perf_counter() - started


def recover_unfinished_rounds(db: Database) -> int:
    """Rounds a previous process left running or waiting are marked interrupted or abandoned.

    A running round keeps every step that was flushed; its row gets the count, the last score and, as its
    end, the time of its last recorded step (or its start, or its creation: an empty ``ended_at`` would
    read as "still running" in the exports).
    """
    def apply(session: Session) -> int:
        rows = session.scalars(select(Round).where(
            Round.status.in_([RoundStatus.RUNNING.value, RoundStatus.CREATED.value]))).all()
        for row in rows:
            steps, score, last = session.execute(
                select(func.count(), func.max(Step.score), func.max(Step.server_time))
                .where(Step.round_id == row.id)).one()
            running = row.status == RoundStatus.RUNNING.value
            row.status = (RoundStatus.INTERRUPTED if running else RoundStatus.ABANDONED).value
            row.end_detail = "the server process that ran it stopped"
            row.steps_played = int(steps)
            row.final_score = float(score or 0.0)
            row.ended_at = (dt.datetime.fromtimestamp(float(last), dt.UTC) if last is not None
                            else row.started_at or row.created_at)
        return len(rows)

    count = db.write_sync(apply)
    if count:
        log.warning("marked %d rounds left over from a previous server process as ended", count)
    return count
