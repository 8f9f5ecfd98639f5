"""The playing side of E3T: what a trained E3T, self-play, MEP, FCP or PBT checkpoint loads into.

Kept apart from the training script (``agents.e3t``) so that the evaluation cache, whose key hashes
the code that plays games (``agents.eval_cache.CODE_FILES``), survives edits to training.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from agents.checkpoint import CheckpointError, CheckpointHeader
from agents.networks import NetworkConfig, PartnerPredictor, PolicyNet
from agents.overcooked.encoding import LOSSLESS_CHANNELS, LOSSLESS_VERSION, LosslessEncoder
from agents.overcooked.engine import Engine, State
from agents.overcooked.layouts import Layout, LayoutError, load_layout, parse_grid
from agents.policy import Policy, PolicyInfo, PolicySession


def choose_actions(probs: torch.Tensor, *, deterministic: bool, generator: torch.Generator | None) -> torch.Tensor:
    """(B,) int64 actions from (B, 6) probabilities: the most likely, or one sample per row."""
    if deterministic:
        return probs.argmax(dim=1)
    return torch.multinomial(probs, 1, generator=generator)[:, 0]


class E3TPolicy(Policy):
    """A trained E3T / self-play policy (and later MEP / FCP / PBT, which share the networks).

    Sessions (``session(layout=..., seat=...)``) serve the study server, which steps several at once
    with ``act_many``; ``batched_session`` plays B games for the evaluation harness. All three keep the
    partner history as pair embeddings and step through ``step_games``. ``act_batch(obs, hist_obs,
    hist_act, deterministic=...)`` computes the same from an explicit history (the reference the
    sessions are tested against):

    - ``obs``: (B, 26, H, W) the acting player's own lossless view (``LosslessEncoder`` ``[:, seat]``);
    - ``hist_obs``: (B, k, 26, H, W) that player's views at the last k steps, oldest first;
    - ``hist_act``: (B, k) the partner's actions at those steps, -1 for slots before the episode
      started (their observations are ignored);
    - returns actions (B,) int64, action probabilities (B, 6) and the predicted partner action
      distribution (B, 6), or None for policies without a predictor (which ignore the history).

    ``deterministic=True`` takes the most likely action instead of sampling.
    """

    def __init__(self, *, policy_net: PolicyNet, predictor: PartnerPredictor | None, layout: Layout,
                 rules: str = "paper", horizon: int = 400, info: PolicyInfo | None = None,
                 deterministic: bool = False) -> None:
        self.policy_net = policy_net.eval()
        self.predictor = predictor.eval() if predictor is not None else None
        self.layout = layout
        self.rules = rules
        self.horizon = horizon
        self.context_len = policy_net.config.context_len
        self.deterministic = deterministic
        self.info = info or PolicyInfo(name="e3t", algorithm="e3t", layout=layout.name)
        self._pad: torch.Tensor | None = None  # the predictor's pair embedding of an empty history slot

    @torch.no_grad()
    def predict_partner(self, obs: torch.Tensor | np.ndarray, hist_obs: torch.Tensor | np.ndarray,
                        hist_act: torch.Tensor | np.ndarray) -> torch.Tensor | None:
        """(B, 6) predicted distribution of the partner's next action (None without a predictor)."""
        if self.predictor is None:
            return None
        return torch.softmax(self.predictor(torch.as_tensor(obs), torch.as_tensor(hist_obs),
                                            torch.as_tensor(hist_act, dtype=torch.long)), dim=1)

    @torch.no_grad()
    def act_batch(self, obs: torch.Tensor | np.ndarray, hist_obs: torch.Tensor | np.ndarray | None = None,
                  hist_act: torch.Tensor | np.ndarray | None = None, *, deterministic: bool = False,
                  generator: torch.Generator | None = None) -> tuple[np.ndarray, torch.Tensor, torch.Tensor | None]:
        obs_t = torch.as_tensor(obs, dtype=torch.float32)
        pred = None
        if self.predictor is not None:
            if hist_obs is None or hist_act is None:
                raise ValueError("this policy has a partner-prediction module: give hist_obs and hist_act")
            pred = self.predict_partner(obs_t, hist_obs, hist_act)
        logits, _ = self.policy_net(obs_t, pred)
        probs = torch.softmax(logits, dim=1)
        return choose_actions(probs, deterministic=deterministic, generator=generator).numpy(), probs, pred

    def pad_pair(self) -> torch.Tensor:
        """The predictor's pair embedding of an empty history slot, computed once."""
        if self._pad is None and self.predictor is not None:
            with torch.no_grad():
                self._pad = self.predictor.pad_pair()
        assert self._pad is not None
        return self._pad

    @torch.no_grad()
    def step_games(self, obs: np.ndarray, history: GameHistory, partner_last_actions: np.ndarray | Sequence[int],
                   timestep: np.ndarray) -> tuple[torch.Tensor, torch.Tensor | None, GameHistory]:
        """One step of B games: action probabilities (B, 6), the predicted partner action (B, 6) or
        None, and the updated history. ``obs`` (B, 26, H, W) is each game's own view, ``timestep``
        (B,) its time in the episode and ``partner_last_actions`` (B,) -1 on a game's first step."""
        obs_t = torch.from_numpy(np.ascontiguousarray(obs, dtype=np.float32))
        pred = None
        predictor = self.predictor
        if predictor is not None:
            last = torch.as_tensor(np.asarray(partner_last_actions, dtype=np.int64))
            fresh = (last < 0) | torch.from_numpy(np.asarray(timestep) == 0)
            ring = torch.cat([history.ring[:, 1:], predictor.pair(history.prev_emb, last).unsqueeze(1)], dim=1)
            ring[fresh] = self.pad_pair()
            emb = predictor.embed(obs_t)
            pred = torch.softmax(predictor.logits_from(emb, ring), dim=1)
            history = GameHistory(ring, emb)
        logits, _ = self.policy_net(obs_t, pred)
        return torch.softmax(logits, dim=1), pred, history

    def act_many(self, sessions: Sequence[PolicySession], states: Sequence[State],
                 partner_last_actions: Sequence[int | None]) -> list[int]:
        """What each of its sessions' ``act`` would return, computed in one forward pass (the server
        batches the games that share this policy); each session keeps its own history and random stream."""
        own = [s for s in sessions if isinstance(s, E3TSession) and s.policy is self]
        if len(own) != len(sessions):
            raise ValueError("act_many takes sessions of this policy only")
        for state in states:
            if state.batch_size != 1:
                raise ValueError(f"a session acts on a batch of one state, got {state.batch_size}")
        games = [s.batched for s in own]
        obs = np.concatenate([g.view(state) for g, state in zip(games, states, strict=True)])
        last = [-1 if a is None else int(a) for a in partner_last_actions]
        timestep = np.concatenate([state.timestep for state in states])
        probs, pred, history = self.step_games(obs, GameHistory.cat([g.history for g in games]), last, timestep)
        actions = []
        for i, game in enumerate(games):
            game.history = history.row(i)
            game.last_prediction = None if pred is None else pred[i:i + 1]
            actions.append(int(choose_actions(probs[i:i + 1], deterministic=self.deterministic,
                                              generator=game.generator)[0]))
        return actions

    def _check_seat_and_layout(self, layout: Layout, seat: int) -> None:
        if seat not in (0, 1):
            raise ValueError(f"seat must be 0 or 1, got {seat}")
        if layout != self.layout:
            raise ValueError(f"{self.info.name} was trained on layout {self.layout.name!r}, not {layout.name!r}")

    def session(self, *, layout: Layout, seat: int, seed: int = 0) -> PolicySession:
        self._check_seat_and_layout(layout, seat)
        return E3TSession(self, seat=seat, seed=seed)

    def batched_session(self, *, layout: Layout, seat: int, batch_size: int, seed: int) -> E3TBatched:
        """``seat`` of ``batch_size`` games at once (the evaluation harness's path, see ``agents.play``)."""
        self._check_seat_and_layout(layout, seat)
        return E3TBatched(self, seat=seat, batch_size=batch_size, seed=seed)


@dataclass
class GameHistory:
    """The partner history of B games as the predictor needs it: the last k pair embeddings (oldest
    first) and the predictor's embedding of each game's previous view."""

    ring: torch.Tensor  # (B, k, hidden); (B, 0) for a policy without a predictor
    prev_emb: torch.Tensor  # (B, D)

    @staticmethod
    def empty(policy: E3TPolicy, batch_size: int) -> GameHistory:
        """B games before their first step: every slot is the padding."""
        if policy.predictor is None:
            return GameHistory(torch.empty(batch_size, 0), torch.empty(batch_size, 0))
        return GameHistory(policy.pad_pair().expand(batch_size, policy.context_len, -1).clone(),
                           torch.zeros(batch_size, policy.predictor.trunk.out_dim))

    @staticmethod
    def cat(histories: Sequence[GameHistory]) -> GameHistory:
        return GameHistory(torch.cat([h.ring for h in histories]), torch.cat([h.prev_emb for h in histories]))

    def row(self, i: int) -> GameHistory:
        return GameHistory(self.ring[i:i + 1], self.prev_emb[i:i + 1])


class E3TBatched:
    """One E3T policy in one seat of B games; keeps each game's last k partner pairs as embeddings.

    The predictor's pair embedding of a (view, partner action) step is computed once, when the
    partner's action becomes known, and kept in a ring of k, so each step runs the conv trunk twice
    (the predictor's and the policy's, on the current view) rather than on all k + 1 views again.
    It computes what ``E3TPolicy.act_batch`` computes from the explicit history (tested).
    """

    def __init__(self, policy: E3TPolicy, *, seat: int, batch_size: int, seed: int) -> None:
        self.policy = policy
        self.seat = seat
        self.batch_size = batch_size
        self.encoder = LosslessEncoder(Engine(policy.layout, rules=policy.rules,  # type: ignore[arg-type]
                                              horizon=policy.horizon))
        self.generator = torch.Generator().manual_seed(int(seed))
        self.history = GameHistory.empty(policy, batch_size)
        self.last_prediction: torch.Tensor | None = None  # (B, 6) after each step, None without a predictor

    @property
    def partner_prediction(self) -> np.ndarray | None:
        """The last step's predicted partner action distribution, as ``agents.play`` reads it."""
        return None if self.last_prediction is None else self.last_prediction.numpy().astype(np.float64)

    def view(self, state: State) -> np.ndarray:
        return self.encoder.encode(state)[:, self.seat]

    def act_batch(self, state: State, partner_last_actions: np.ndarray) -> np.ndarray:
        """(B,) actions; ``partner_last_actions`` (B,) is -1 on a game's first step (its history is empty)."""
        probs, pred, self.history = self.policy.step_games(self.view(state), self.history, partner_last_actions,
                                                           np.asarray(state.timestep))
        self.last_prediction = pred
        return choose_actions(probs, deterministic=self.policy.deterministic, generator=self.generator).numpy()


class E3TSession(PolicySession):
    """One E3T policy in one seat of one game (the study server's path): ``E3TBatched`` with B = 1.

    The server may step several such sessions in one forward pass with ``E3TPolicy.act_many``."""

    def __init__(self, policy: E3TPolicy, *, seat: int, seed: int) -> None:
        self.policy = policy
        self.seat = seat
        self.seed = seed
        self.reset()

    def reset(self) -> None:
        self.batched = E3TBatched(self.policy, seat=self.seat, batch_size=1, seed=self.seed)

    @property
    def last_prediction(self) -> torch.Tensor | None:
        """(1, 6): the partner action it predicted at its last step (None without a predictor)."""
        return self.batched.last_prediction

    def act(self, state: State, partner_last_action: int | None) -> int:
        return self.policy.act_many([self], [state], [partner_last_action])[0]


def _prefixed(tensors: dict[str, torch.Tensor], prefix: str) -> dict[str, torch.Tensor]:
    return {k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)}


def policy_from_checkpoint(header: CheckpointHeader, tensors: dict[str, torch.Tensor], *, path: Path) -> E3TPolicy:
    """The loader ``agents.load_policy`` dispatches to for e3t, sp, mep, fcp and pbt checkpoints."""
    if header.encoding != LOSSLESS_VERSION:
        raise CheckpointError(path, f"observation encoding {header.encoding!r}; this policy reads {LOSSLESS_VERSION!r}")
    grid = header.config.get("layout_grid", "")
    try:
        layout = parse_grid(grid.split("/"), name=header.layout) if grid else load_layout(header.layout)
    except LayoutError as exc:
        raise CheckpointError(path, f"layout {header.layout!r} cannot be loaded ({exc})") from exc
    net = dict(header.network)
    has_predictor = bool(net.pop("predictor", False))
    try:
        config = NetworkConfig(**net)
    except TypeError as exc:
        raise CheckpointError(path, f"header's network config is not one of ours ({exc})") from exc
    if config.in_channels != LOSSLESS_CHANNELS:
        raise CheckpointError(path, f"network reads {config.in_channels} channels, "
                                    f"the encoding has {LOSSLESS_CHANNELS}")
    if (config.height, config.width) != (layout.height, layout.width):
        raise CheckpointError(path, f"network is for a {config.height}x{config.width} grid, layout "
                                    f"{layout.name!r} is {layout.height}x{layout.width}")
    policy_net = PolicyNet(config)
    predictor = PartnerPredictor(config) if has_predictor else None
    try:
        policy_net.load_state_dict(_prefixed(tensors, "policy."), strict=True)
        if predictor is not None:
            predictor.load_state_dict(_prefixed(tensors, "predictor."), strict=True)
    except RuntimeError as exc:
        raise CheckpointError(path, f"weights do not match the header's network ({exc})") from exc
    info = PolicyInfo(name=path.stem, algorithm=header.algorithm, layout=header.layout,
                      extra=dataclasses.asdict(header))
    return E3TPolicy(policy_net=policy_net, predictor=predictor, layout=layout, rules=header.rules,
                     horizon=int(header.config.get("horizon", 400)), info=info)
