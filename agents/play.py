"""Batched play: the fast acting protocol the evaluation harness calls, and its per-game fallback.

The server plays one game at a time through ``Policy.session(...).act(...)``. Evaluation plays
hundreds of games at once, so a policy may also offer a batched path, by defining

    def batched_session(self, *, layout: Layout, seat: int, batch_size: int, seed: int) -> BatchedSession

where the returned object plays ``seat`` of ``batch_size`` games that start together and keeps
the per-game partner history itself (see ``BatchedSession``). ``open_batched_session`` picks, in
this order:

1. the policy's own ``batched_session`` (BC and E3T-network policies have one; the server's
   one-game session of E3T is its B = 1 case);
2. ``ScriptedBatched`` for ``ScriptedPolicy``;
3. ``PerGameSessions``: ``batch_size`` ordinary ``PolicySession``\\ s, one after another.

So every loadable checkpoint plays in the harness, with the same weights and the same
policy-loading code as the server.

Partner prediction (E3T, Figure 6): a session that predicts its partner's action may expose the
attribute ``partner_prediction``: after each ``act_batch`` (or ``act``) call, the (B, 6) (or (6,))
probabilities it predicted for the partner's action *in the same step*, or None. The harness
scores their argmax against the partner's real actions. (``E3TSession.last_prediction``, a (1, 6)
tensor, is read the same way.)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from agents.overcooked.engine import (
    DIRECTION_DX,
    DIRECTION_DY,
    INTERACT,
    NOTHING,
    NUM_ACTIONS,
    NUM_EVENTS,
    STAY,
    Engine,
    State,
)
from agents.overcooked.layouts import COUNTER, Layout
from agents.policy import Policy, PolicySession, ScriptedPolicy

BATCHED_SESSION_METHOD = "batched_session"
NO_ACTION = -1  # partner_last_actions on the first step of a game


@runtime_checkable
class BatchedSession(Protocol):
    """One policy playing one seat of B games that start at the same step."""

    def act_batch(self, state: State, partner_last_actions: np.ndarray) -> np.ndarray:
        """(B,) int actions 0..5 for this seat; ``partner_last_actions`` is (B,) int, NO_ACTION on step one."""
        ...


class PerGameSessions:
    """The fallback batched path: one ``PolicySession`` per game, stepped one after another."""

    def __init__(self, policy: Policy, *, layout: Layout, seat: int, batch_size: int, seed: int) -> None:
        seeds = np.random.SeedSequence([seed, batch_size]).generate_state(batch_size)
        self.sessions: list[PolicySession] = [policy.session(layout=layout, seat=seat, seed=int(s))
                                              for s in seeds]
        self.partner_prediction: np.ndarray | None = None

    def act_batch(self, state: State, partner_last_actions: np.ndarray) -> np.ndarray:
        actions = np.empty(len(self.sessions), dtype=np.int64)
        predictions: list[np.ndarray] = []
        for i, session in enumerate(self.sessions):
            last = int(partner_last_actions[i])
            actions[i] = session.act(state.index(i), None if last == NO_ACTION else last)
            pred = _prediction_of(session)
            if pred is not None:
                predictions.append(pred.reshape(NUM_ACTIONS))
        self.partner_prediction = np.stack(predictions) if len(predictions) == len(self.sessions) else None
        return actions


def _prediction_of(session: object) -> np.ndarray | None:
    pred = getattr(session, "partner_prediction", None)
    if pred is None:
        pred = getattr(session, "last_prediction", None)
    if pred is None:
        return None
    if hasattr(pred, "detach"):  # a torch tensor
        pred = pred.detach().cpu().numpy()
    return np.asarray(pred, dtype=np.float64)


class ScriptedBatched:
    """The batched path of ``ScriptedPolicy``: 'stay' never moves, 'random' is uniform."""

    def __init__(self, kind: str, *, batch_size: int, seed: int) -> None:
        if kind not in ScriptedPolicy.KINDS:
            raise ValueError(f"unknown scripted policy {kind!r}; known: {', '.join(ScriptedPolicy.KINDS)}")
        self.kind = kind
        self.batch_size = batch_size
        self._rng = np.random.default_rng(seed)

    def act_batch(self, state: State, partner_last_actions: np.ndarray) -> np.ndarray:
        if self.kind == "stay":
            return np.full(self.batch_size, STAY, dtype=np.int64)
        return self._rng.integers(NUM_ACTIONS, size=self.batch_size)


def open_batched_session(policy: Policy, *, layout: Layout, seat: int, batch_size: int,
                         seed: int) -> BatchedSession:
    """The policy's own batched path if it has one, else per-game sessions behind the same protocol."""
    if seat not in (0, 1):
        raise ValueError(f"seat must be 0 or 1, got {seat}")
    factory = getattr(policy, BATCHED_SESSION_METHOD, None)
    if factory is not None:
        session: BatchedSession = factory(layout=layout, seat=seat, batch_size=batch_size, seed=seed)
        return session
    if isinstance(policy, ScriptedPolicy):
        return ScriptedBatched(policy.kind, batch_size=batch_size, seed=seed)
    return PerGameSessions(policy, layout=layout, seat=seat, batch_size=batch_size, seed=seed)


@dataclass(frozen=True)
class GamesResult:
    """Outcome of B games played to the horizon."""

    sparse_return: np.ndarray  # (B,) float: team delivery reward per game
    prediction_hits: np.ndarray | None  # (B, 2) int: correct argmax partner predictions per seat, or None
    prediction_counts: np.ndarray | None  # (B, 2) int: steps with a prediction per seat
    events: np.ndarray  # (B, 2, NUM_EVENTS) int: shaped-reward events per seat (EVENT_NAMES order)
    deliveries: np.ndarray  # (B, 2) int: soups delivered per seat
    counter_traffic: np.ndarray  # (B, 2, 2, C) int: per seat, objects put on (0) and taken from (1) each counter
    counter_cells: tuple[tuple[int, int], ...]  # (x, y) of counter c, in the layout's row-major order

    @property
    def counter_exchanges(self) -> np.ndarray:
        """(B, 2, 2) int: per seat, objects put on any counter and taken from any counter."""
        return self.counter_traffic.sum(axis=3)


def counter_exchanges(engine: Engine, state: State, actions: np.ndarray, held_after: np.ndarray) -> np.ndarray:
    """(B, 2, 2) int: whether each player put an object on a counter (0) or took one from it (1) this step.

    What hand-overs look like (forced_coordination has no other way to cook): interactions come
    before movement, so the counter a player acts on is the one its pre-step position and
    orientation face, and its held object before and after says which way the object went.
    """
    x, y = faced_cells(state)
    at_counter = (actions == INTERACT) & (engine.layout.terrain[y, x] == COUNTER)
    put = at_counter & (state.held != NOTHING) & (held_after == NOTHING)
    took = at_counter & (state.held == NOTHING) & (held_after != NOTHING)
    return np.stack([put, took], axis=2).astype(np.int64)


def faced_cells(state: State) -> tuple[np.ndarray, np.ndarray]:
    """(B, 2) int x and y of the cell each player faces (the one an interaction acts on)."""
    return state.pos[..., 0] + DIRECTION_DX[state.ori], state.pos[..., 1] + DIRECTION_DY[state.ori]


def play_games(engine: Engine, sessions: tuple[BatchedSession, BatchedSession], batch_size: int) -> GamesResult:
    """Play ``batch_size`` games from the layout's start to the engine's horizon; seat i is ``sessions[i]``."""
    if engine.auto_reset:
        raise ValueError("play_games needs an engine built with auto_reset=False")
    state = engine.reset(batch_size)
    last = np.full((batch_size, 2), NO_ACTION, dtype=np.int64)
    returns = np.zeros(batch_size, dtype=np.float64)
    hits = np.zeros((batch_size, 2), dtype=np.int64)
    counts = np.zeros((batch_size, 2), dtype=np.int64)
    events = np.zeros((batch_size, 2, NUM_EVENTS), dtype=np.int64)
    deliveries = np.zeros((batch_size, 2), dtype=np.int64)
    cells = tuple(engine.layout.cells(COUNTER))
    counter_index = np.full(engine.layout.terrain.shape, -1, dtype=np.int64)  # (y, x) -> counter c
    for c, (x, y) in enumerate(cells):
        counter_index[y, x] = c
    traffic = np.zeros((batch_size, 2, 2, len(cells)), dtype=np.int64)
    for _ in range(engine.horizon):
        actions = np.empty((batch_size, 2), dtype=np.int64)
        predictions: list[np.ndarray | None] = []
        for seat in (0, 1):
            actions[:, seat] = sessions[seat].act_batch(state, last[:, 1 - seat])
            pred = _prediction_of(sessions[seat])
            predictions.append(None if pred is None else pred.reshape(batch_size, NUM_ACTIONS))
        for seat, pred in enumerate(predictions):
            if pred is not None:
                hits[:, seat] += np.argmax(pred, axis=1) == actions[:, 1 - seat]
                counts[:, seat] += 1
        result = engine.step(state, actions)
        returns += result.sparse_reward.sum(axis=1)
        events += result.events
        deliveries += result.sparse_reward > 0  # at most one delivery per player and step
        game, player, way = np.nonzero(counter_exchanges(engine, state, actions, result.state.held))
        if len(game):
            faced_x, faced_y = faced_cells(state)
            cell = counter_index[faced_y[game, player], faced_x[game, player]]
            np.add.at(traffic, (game, player, way, cell), 1)
        state = result.state
        last = actions
    predicted = bool(counts.any())
    return GamesResult(returns, hits if predicted else None, counts if predicted else None, events, deliveries,
                       traffic, cells)
