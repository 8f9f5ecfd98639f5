"""One forward pass for the games that share an agent: coalesces their action requests.

Each game asks for its agent's next action right after a step, a whole tick before it needs it
(``server.game``). Games of the same policy that ask within ``window_s`` of each other are sent
to the inference pool together, as one ``policy.act_many(sessions, states, partner_last_actions)``
call, so 100 games of one E3T agent cost one batched forward of 100 rather than 100 forwards of
one. Policies without ``act_many`` (scripted, behaviour-cloned) are not batched.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass, field
from typing import Any

from agents.overcooked.engine import State
from agents.policy import Policy, PolicySession


def can_batch(policy: Policy) -> bool:
    return callable(getattr(policy, "act_many", None))


@dataclass
class _Pending:
    sessions: list[PolicySession] = field(default_factory=list)
    states: list[State] = field(default_factory=list)
    last_actions: list[int | None] = field(default_factory=list)
    futures: list[asyncio.Future[int]] = field(default_factory=list)


class InferenceBatcher:
    """Collects ``submit`` calls per policy for ``window_s`` (or ``max_batch`` requests), then runs them
    as one ``act_many`` on ``pool``. ``on_batch(size, ms)`` is told each batch's size and compute time."""

    def __init__(self, pool: Executor, *, window_s: float = 0.002, max_batch: int = 256,
                 on_batch: Callable[[int, float], None] | None = None) -> None:
        self._pool = pool
        self._window_s = window_s
        self._max_batch = max_batch
        self._on_batch = on_batch
        self._pending: dict[int, tuple[Policy, _Pending]] = {}

    def submit(self, policy: Policy, session: PolicySession, state: State,
               partner_last_action: int | None) -> asyncio.Future[int]:
        """The session's next action, as a future resolved when its batch has run."""
        loop = asyncio.get_running_loop()
        future: asyncio.Future[int] = loop.create_future()
        key = id(policy)
        if key not in self._pending:
            self._pending[key] = (policy, _Pending())
            loop.call_later(self._window_s, self._flush, key)
        pending = self._pending[key][1]
        pending.sessions.append(session)
        pending.states.append(state)
        pending.last_actions.append(partner_last_action)
        pending.futures.append(future)
        if len(pending.futures) >= self._max_batch:
            self._flush(key)
        return future

    def _flush(self, key: int) -> None:
        entry = self._pending.pop(key, None)
        if entry is None:  # already sent because it was full
            return
        policy, pending = entry
        loop = asyncio.get_running_loop()
        work = loop.run_in_executor(self._pool, self._run, policy, pending)
        work.add_done_callback(lambda done: self._resolve(pending, done))

    def _run(self, policy: Policy, pending: _Pending) -> list[int]:
        started = time.perf_counter()
        act_many: Any = getattr(policy, "act_many")  # noqa: B009 - checked by can_batch
        actions = [int(a) for a in act_many(pending.sessions, pending.states, pending.last_actions)]
        if self._on_batch is not None:
            self._on_batch(len(actions), (time.perf_counter() - started) * 1000.0)
        return actions

    @staticmethod
    def _resolve(pending: _Pending, done: asyncio.Future[list[int]]) -> None:
        for i, future in enumerate(pending.futures):
            if future.done():  # its game ended meanwhile and cancelled it
                continue
            if done.cancelled():  # the pool was shut down
                future.cancel()
            elif (error := done.exception()) is not None:
                future.set_exception(error)
            else:
                future.set_result(done.result()[i])
