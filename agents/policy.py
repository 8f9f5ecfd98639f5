"""What a playing agent is, for evaluation and for the study server.

A ``Policy`` is loaded once (from a checkpoint, or a scripted rule); each game gets its own
``PolicySession``, which keeps whatever partner history the policy needs (E3T's last five
observations and partner actions). Sessions act on engine states of a batch of one.

Two optional, faster paths a policy may offer: ``batched_session(...)`` plays one seat of B games
that start together (the evaluation harness, see ``agents.play``), and ``act_many(sessions,
states, partner_last_actions)`` steps several of its own sessions of separate games in one forward
pass, returning what each session's ``act`` would (the study server, see ``server.batcher``).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agents.overcooked.engine import NUM_ACTIONS, STAY, State
from agents.overcooked.layouts import Layout


@dataclass(frozen=True)
class PolicyInfo:
    """What a policy is: shown in logs, stored with every game the server records."""

    name: str  # unique within a checkpoint folder, e.g. "e3t_cramped_room_s0"
    algorithm: str  # "e3t", "mep", "sp", "bc", "scripted", ...
    layout: str | None  # the layout it was trained for; None if it plays any layout
    extra: dict[str, Any] = field(default_factory=dict)  # the checkpoint header, where there is one


class PolicySession(ABC):
    """One policy playing one seat of one game."""

    @abstractmethod
    def act(self, state: State, partner_last_action: int | None) -> int:
        """The action (0..5) for this step; ``partner_last_action`` is None on the first step."""

    def reset(self) -> None:  # noqa: B027 (optional hook: stateless sessions need nothing)
        """Forget the partner history (a new episode with the same partner)."""


class Policy(ABC):
    info: PolicyInfo

    @abstractmethod
    def session(self, *, layout: Layout, seat: int, seed: int = 0) -> PolicySession:
        """A fresh session playing ``seat`` (0 or 1) on ``layout``; raises ValueError on a wrong layout."""


class _StaySession(PolicySession):
    def act(self, state: State, partner_last_action: int | None) -> int:
        return STAY


class _RandomSession(PolicySession):
    def __init__(self, seed: int) -> None:
        self._seed = seed
        self._rng = np.random.default_rng(seed)

    def act(self, state: State, partner_last_action: int | None) -> int:
        return int(self._rng.integers(NUM_ACTIONS))

    def reset(self) -> None:
        self._rng = np.random.default_rng(self._seed)


class ScriptedPolicy(Policy):
    """Rule-based partners for the tutorial and tests: 'stay' never moves, 'random' is uniform."""

    KINDS = ("stay", "random")

    def __init__(self, kind: str) -> None:
        if kind not in self.KINDS:
            raise ValueError(f"unknown scripted policy {kind!r}; known: {', '.join(self.KINDS)}")
        self.kind = kind
        self.info = PolicyInfo(name=kind, algorithm="scripted", layout=None)

    def session(self, *, layout: Layout, seat: int, seed: int = 0) -> PolicySession:
        if seat not in (0, 1):
            raise ValueError(f"seat must be 0 or 1, got {seat}")
        return _StaySession() if self.kind == "stay" else _RandomSession(seed)
