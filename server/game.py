"""One game: an explicit phase machine whose tick loop owns the engine state.

The websocket handler only validates messages and hands them here (``handle``); the loop
steps the engine once per tick against absolute deadlines (``t0 + k * tick`` on the event
loop's clock, so lateness never accumulates), applying at most one human key press per tick
(see ``server.inputs``) and the agent's action. The agent's action for the next tick is
computed right after each step, from exactly the state and partner action it would see at
tick time, so its inference overlaps the wait instead of delaying the tick.
"""

from __future__ import annotations

import asyncio
import datetime as dt
import enum
import logging
import secrets
import time
from collections.abc import Callable
from concurrent.futures import Executor
from typing import Any, Literal

import numpy as np
from sqlalchemy.orm import Session

from agents.overcooked.engine import STAY, Engine, RulesName, State
from agents.overcooked.layouts import Layout
from agents.overcooked.state_dict import state_to_dict
from agents.policy import Policy, PolicySession
from server.batcher import InferenceBatcher
from server.inputs import InputBuffer, KeyPress
from server.metrics import Metrics
from server.models import Round, RoundStatus
from server.outbox import Outbox
from server.protocol import (
    ActionDroppedMessage,
    ActionMessage,
    ErrorMessage,
    GameStartMessage,
    PingMessage,
    PongMessage,
    ReadyMessage,
    RoundEndMessage,
    StateMessage,
)
from server.recorder import Recorder

log = logging.getLogger(__name__)
DEFAULT_COLOURS = ("blue", "green")


class Phase(enum.Enum):
    WAITING = "waiting"  # created, no client yet
    CONNECTED = "connected"  # a client is attached, waiting for its 'ready'
    RUNNING = "running"  # ticking
    ENDED = "ended"


_NEXT = {Phase.WAITING: {Phase.CONNECTED, Phase.ENDED}, Phase.CONNECTED: {Phase.RUNNING, Phase.ENDED},
         Phase.RUNNING: {Phase.ENDED}, Phase.ENDED: set()}


class IllegalTransition(RuntimeError):
    """A message or call that does not fit the game's phase."""


class GameSession:
    def __init__(self, *, round_id: int, layout: Layout, policy: Policy, human_seat: int, seed: int,
                 tick_s: float, round_steps: int, rules: RulesName, input_capacity: int,
                 ready_timeout_s: float, max_pending_rows: int, agent_label: str, colours: tuple[str, str],
                 recorder: Recorder, metrics: Metrics, inference_pool: Executor | None,
                 batcher: InferenceBatcher | None = None) -> None:
        if human_seat not in (0, 1):
            raise ValueError(f"human_seat must be 0 or 1, got {human_seat}")
        self.round_id = round_id
        self.layout = layout
        self.policy = policy
        self.human_seat = human_seat
        self.agent_seat = 1 - human_seat
        self.seed = seed
        self.tick_s = tick_s
        self.round_steps = round_steps
        self.agent_label = agent_label
        self.colours = colours
        self.engine = Engine(layout, rules=rules, horizon=round_steps, auto_reset=False)
        self.inputs = InputBuffer(capacity=input_capacity)
        self._agent: PolicySession = policy.session(layout=layout, seat=self.agent_seat, seed=seed)
        self._pool = inference_pool  # None: act inline on the event loop (scripted agents take microseconds)
        self._batcher = batcher  # set: one forward pass with the other games of this policy (server.batcher)
        self._recorder = recorder
        self._metrics = metrics
        self._ready_timeout_s = ready_timeout_s
        self._max_pending_rows = max_pending_rows
        self._phase = Phase.WAITING
        self._ready = asyncio.Event()
        self._stop: tuple[RoundStatus, str] | None = None
        self._outbox: Outbox | None = None
        self.state: State = self.engine.reset(1)
        self.state_dict: dict[str, Any] = state_to_dict(layout, self.state)
        self.timestep = 0
        self.score = 0.0
        self.status = RoundStatus.CREATED
        self.task: asyncio.Task[None] | None = None
        self.on_end: Callable[[GameSession], None] | None = None
        # Whoever holds the ticket may connect: round ids are sequential, so the id alone would let anyone
        # who guesses it take a participant's game.
        self.ticket = secrets.token_urlsafe(16)

    @property
    def ws_path(self) -> str:
        """Where the one client of this game connects (the ticket is checked there)."""
        return f"/ws/games/{self.round_id}?ticket={self.ticket}"

    @property
    def phase(self) -> Phase:
        return self._phase

    def _move(self, to: Phase) -> None:
        if to not in _NEXT[self._phase]:
            raise IllegalTransition(f"game {self.round_id} cannot go from {self._phase.value} to {to.value}")
        self._phase = to

    def start(self) -> None:
        """Start the game's task (it waits for a client's 'ready', then ticks)."""
        self.task = asyncio.create_task(self._main(), name=f"game-{self.round_id}")

    # -- what the websocket handler calls ---------------------------------------------------

    def attach(self, outbox: Outbox) -> GameStartMessage:
        """A client connects; raises IllegalTransition if one already did or the game is over."""
        if self._phase is not Phase.WAITING:
            raise IllegalTransition(f"game {self.round_id} is {self._phase.value}; it takes one connection, once")
        self._move(Phase.CONNECTED)
        self._outbox = outbox
        self._recorder.event(round_id=self.round_id, kind="connected")
        return GameStartMessage(game_id=self.round_id, layout=self.layout.name, grid=self.layout.grid,
                                seat=self.human_seat, colours=list(self.colours), agent_label=self.agent_label,
                                tick_ms=self.tick_s * 1000.0, round_steps=self.round_steps, state=self.state_dict)

    def handle(self, message: ReadyMessage | ActionMessage | PingMessage, *, received_at: float) -> None:
        """One valid client message; replies go to the outbox."""
        if isinstance(message, PingMessage):
            self._send(PongMessage(nonce=message.nonce, client_time=message.client_time,
                                   server_time=time.time() * 1000.0))
        elif isinstance(message, ReadyMessage):
            if self._phase is Phase.CONNECTED:
                self._ready.set()
            else:
                self.protocol_error("not_running", f"'ready' while the game is {self._phase.value}")
        elif self._phase is not Phase.RUNNING and not (self._phase is Phase.CONNECTED and self._ready.is_set()):
            self._drop(message.seq, "not_running")
        else:
            press = KeyPress(seq=message.seq, action=message.action, client_time=message.client_time,
                             received_at=received_at)
            if not self.inputs.offer(press):
                self._drop(message.seq, "buffer_full")

    def protocol_error(self, code: str, detail: str, *, raw_size: int | None = None) -> None:
        """Answer and record a message the game could not use; the game goes on."""
        self._send(ErrorMessage(code=code, detail=detail))
        info: dict[str, Any] = {"code": code, "detail": detail[:500]}
        if raw_size is not None:
            info["size"] = raw_size
        self._recorder.event(round_id=self.round_id, kind="protocol_error", timestep=self.timestep, detail=info)

    def detach(self, *, server_closing: bool = False) -> None:
        """The client went away: a running round ends as disconnected, a waiting one as abandoned;
        if the server itself is closing the socket (shutdown), the round is interrupted."""
        if self._phase is Phase.ENDED:
            pass
        elif server_closing:
            self.request_stop(RoundStatus.INTERRUPTED, "the server stopped")
        elif self._phase is Phase.RUNNING or self._ready.is_set():
            self.request_stop(RoundStatus.DISCONNECTED, "the client disconnected")
        else:
            self.request_stop(RoundStatus.ABANDONED, "the client disconnected before 'ready'")
        self._recorder.event(round_id=self.round_id, kind="disconnected", timestep=self.timestep)

    def rate_limited(self, detail: str) -> None:
        """The client started sending faster than its rate: tell it once (not recorded per message;
        the count is recorded when the connection closes)."""
        self._send(ErrorMessage(code="rate_limited", detail=detail))

    def connection_closed(self, *, dropped_messages: int, throttled_messages: int = 0) -> None:
        """The socket is gone; keep how many messages a slow reader made the outbox drop, and how
        many of the client's messages the rate limit dropped."""
        if dropped_messages:
            self._metrics.messages_dropped += dropped_messages
            self._recorder.event(round_id=self.round_id, kind="messages_dropped", timestep=self.timestep,
                                 detail={"count": dropped_messages})
        if throttled_messages:
            self._metrics.messages_throttled += throttled_messages
            self._recorder.event(round_id=self.round_id, kind="messages_throttled", timestep=self.timestep,
                                 detail={"count": throttled_messages})

    def request_stop(self, status: RoundStatus, detail: str) -> None:
        """End the round at the next tick (or now, if it is not ticking yet)."""
        if self._stop is None:
            self._stop = (status, detail)
        self._ready.set()

    # -- the game's own task -----------------------------------------------------------------

    def _send(self, message: Any) -> None:
        if self._outbox is not None:
            self._outbox.put(message)

    def _drop(self, seq: int, reason: Literal["buffer_full", "not_running"]) -> None:
        self._send(ActionDroppedMessage(seq=seq, reason=reason))
        self._recorder.event(round_id=self.round_id, kind="action_dropped", timestep=self.timestep,
                             detail={"seq": seq, "reason": reason})

    async def _main(self) -> None:
        status, detail = RoundStatus.ERROR, "the game task ended unexpectedly"
        try:
            try:
                await asyncio.wait_for(self._ready.wait(), timeout=self._ready_timeout_s)
            except TimeoutError:
                self.request_stop(RoundStatus.ABANDONED, f"no 'ready' within {self._ready_timeout_s:g} s")
            if self._stop is None:
                self._move(Phase.RUNNING)
                await self._tick_loop()
            status, detail = self._stop or (RoundStatus.COMPLETED, "all steps played")
        except asyncio.CancelledError:
            status, detail = RoundStatus.INTERRUPTED, "the server stopped"
            raise
        except Exception as exc:
            log.exception("game %d failed", self.round_id)
            status, detail = RoundStatus.ERROR, f"{type(exc).__name__}: {exc}"
        finally:
            await self._finish(status, detail)

    async def _tick_loop(self) -> None:
        loop = asyncio.get_running_loop()
        started_wall = dt.datetime.now(dt.UTC)
        self._recorder.update(_mark_started(self.round_id, started_wall))
        self.status = RoundStatus.RUNNING
        self._metrics.games_started += 1
        actions = np.full((1, 2), STAY, dtype=np.int64)
        agent_next = self._agent_action(self.state, None)
        t0 = loop.time()
        for k in range(self.round_steps):
            deadline = t0 + (k + 1) * self.tick_s
            delay = deadline - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            if self._stop is not None:
                agent_next.cancel()  # the round is over: nobody will read this action
                return
            agent_action = await agent_next  # normally long done: it was started a tick ago
            if not 0 <= agent_action <= 5:
                raise ValueError(f"agent {self.policy.info.name!r} returned action {agent_action}")
            # Lateness is measured when the step is applied, so waiting for the agent counts too.
            late = loop.time() - deadline
            missed = int(late // self.tick_s) if late >= self.tick_s else 0
            if missed:  # re-anchor the schedule instead of bursting through the ticks we owe
                t0 += missed * self.tick_s
            self._metrics.tick(lateness_ms=late * 1000.0, missed=missed)

            press = self.inputs.take()
            actions[0, self.human_seat] = press.action if press is not None else STAY
            actions[0, self.agent_seat] = agent_action
            result = self.engine.step(self.state, actions)
            reward = result.sparse_reward[0]
            self.score += float(reward.sum())
            self._recorder.step({
                "round_id": self.round_id, "timestep": k, "state": self.state_dict,
                "action_0": int(actions[0, 0]), "action_1": int(actions[0, 1]),
                "reward_0": float(reward[0]), "reward_1": float(reward[1]),
                "events": result.events[0].tolist(), "score": self.score,
                "server_time": time.time(), "lateness_ms": late * 1000.0,
                "human_seq": press.seq if press is not None else None,
                "human_client_time": press.client_time if press is not None else None,
                "human_received_at": press.received_at if press is not None else None,
            })
            self.state = result.state
            self.state_dict = state_to_dict(self.layout, self.state)
            self.timestep = k + 1
            self._send(StateMessage(timestep=self.timestep, state=self.state_dict, score=self.score,
                                    time_left_s=(self.round_steps - self.timestep) * self.tick_s,
                                    actions=[int(actions[0, 0]), int(actions[0, 1])],
                                    applied_seq=press.seq if press is not None else None))
            if self._recorder.backlog > self._max_pending_rows:
                self.request_stop(RoundStatus.STORAGE_ERROR,
                                  f"the database is {self._recorder.backlog} steps behind (limit "
                                  f"{self._max_pending_rows}); ended so that the buffer stays bounded, the "
                                  f"steps are kept and written when it is back")
                return
            if self.timestep < self.round_steps:
                agent_next = self._agent_action(self.state, int(actions[0, self.human_seat]))

    def _agent_action(self, state: State, partner_last_action: int | None) -> asyncio.Future[int]:
        """The agent's next action as a future: computed inline, on the inference pool, or batched."""
        loop = asyncio.get_running_loop()
        if self._batcher is not None:
            return self._batcher.submit(self.policy, self._agent, state, partner_last_action)
        if self._pool is None:
            future: asyncio.Future[int] = loop.create_future()
            try:
                future.set_result(self._timed_act(state, partner_last_action))
            except Exception as exc:
                future.set_exception(exc)
            return future
        return loop.run_in_executor(self._pool, self._timed_act, state, partner_last_action)

    def _timed_act(self, state: State, partner_last_action: int | None) -> int:
        started = time.perf_counter()
        action = int(self._agent.act(state, partner_last_action))
        self._metrics.inferred(games=1, ms=(time.perf_counter() - started) * 1000.0)
        return action

    async def _finish(self, status: RoundStatus, detail: str) -> None:
        if self._phase is not Phase.ENDED:
            self._move(Phase.ENDED)
        self.status = status
        for press in self.inputs.drain():
            self._drop(press.seq, "not_running")
        self._recorder.update(_mark_ended(self.round_id, status=status, detail=detail, steps=self.timestep,
                                          score=self.score, final_state=self.state_dict if self.timestep else None))
        self._metrics.game_ended(status.value)
        try:
            # A storage error means the database is away: say so now rather than after ten failed
            # flushes; the recorder keeps the steps and writes them when it is back.
            saved = status is RoundStatus.STORAGE_ERROR or await self._recorder.flush_until_done(attempts=10)
            if not saved:
                log.error("game %d ended (%s) but its last steps are not in the database yet; still retrying",
                          self.round_id, status.value)
        finally:
            self._send(RoundEndMessage(game_id=self.round_id, reason=status.value, score=self.score,
                                       steps_played=self.timestep))
            if self._outbox is not None:
                self._outbox.close()
            log.info("game %d ended: %s after %d steps, score %g", self.round_id, status.value, self.timestep,
                     self.score)
            if self.on_end is not None:
                self.on_end(self)


def _mark_started(round_id: int, when: dt.datetime) -> Callable[[Session], None]:
    def apply(session: Session) -> None:
        row = session.get_one(Round, round_id)
        row.status = RoundStatus.RUNNING.value
        row.started_at = when
    return apply


def _mark_ended(round_id: int, *, status: RoundStatus, detail: str, steps: int, score: float,
                final_state: dict[str, Any] | None) -> Callable[[Session], None]:
    when = dt.datetime.now(dt.UTC)

    def apply(session: Session) -> None:
        row = session.get_one(Round, round_id)
        row.status = status.value
        row.end_detail = detail[:1000]
        row.ended_at = when
        row.steps_played = steps
        row.final_score = score
        row.final_state = final_state
    return apply
