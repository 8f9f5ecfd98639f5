"""The participant flow on the server: ``study.flow`` over the stored event log, and the games it starts.

Nothing about a participant's progress is stored but the accepted events (``participant_events``,
in order, each with the server's timestamp): every request folds them with
``ParticipantFlow.resume`` and checks the next event with ``advance`` inside the same write
transaction that appends it, so out-of-order calls are refused (``FlowError``) and two requests
cannot both append at one place (the writer thread serialises them; ``seq`` is unique besides).

Rounds end on the server: a game created by the flow calls back when it ends and the round is
settled (``finish_round`` if completed, otherwise ``interrupt_round``, which the protocol turns
into a replay or a skip). A state read that finds the participant playing a game this process no
longer runs settles it the same way, so a restart or a lost callback never leaves anyone stuck.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import datetime as dt
import logging
import secrets
import threading
from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from server.db import Database
from server.game import GameSession, Phase
from server.manager import GameManager
from server.models import Participant, ParticipantEvent, QuestionnaireAnswer, Round, RoundStatus, utcnow
from server.study_agents import AgentTable
from study import flow as F
from study.counterbalance import Assignment, assignment_dict
from study.flow import EventKind, ParticipantFlow, Position, Stage
from study.protocol import Protocol

log = logging.getLogger(__name__)

HUMAN_COLOUR = "#e6ab02"
"""The participant's own hat, the same for everyone and distinct from the agents' colours."""
TUTORIAL_LABEL = "Practice partner"
TUTORIAL_COLOUR = "#7f7f7f"
TOKEN_BYTES = 24  # 192 random bits in the link
_CODE_ALPHABET = "ABCDEFGHJKMNPQRSTUVWXYZ23456789"  # no 0/O, 1/I/L


class ParticipantNotFound(LookupError):
    """No participant has this link."""


@dataclass(frozen=True)
class Loaded:
    """A participant as stored, with their flow folded to the present."""

    participant: Participant
    events: list[ParticipantEvent]
    flow: ParticipantFlow
    position: Position


def iso(moment: dt.datetime | None) -> str:
    """ISO 8601 UTC with milliseconds, as the exports write times; empty for None."""
    if moment is None:
        return ""
    if moment.tzinfo is None:  # SQLite hands back naive datetimes; they were stored as UTC
        moment = moment.replace(tzinfo=dt.UTC)
    moment = moment.astimezone(dt.UTC)
    return moment.strftime("%Y-%m-%dT%H:%M:%S.") + f"{moment.microsecond // 1000:03d}Z"


def completion_code() -> str:
    pick = [secrets.choice(_CODE_ALPHABET) for _ in range(8)]
    return f"E3T-{''.join(pick[:4])}-{''.join(pick[4:])}"


def study_participants(session: Session, protocol: Protocol) -> tuple[list[Participant], dict[str, int]]:
    """The participants assigned under ``protocol`` (its name and its bytes), in index order, and how many
    were assigned under others, by ``"name (sha256 prefix)"``.

    Progress and exports cover the first only: a participant's flow cannot be read under a protocol other
    than their own, so one pilot under ``demo.toml`` (or an edited protocol file) in the same database
    would otherwise fail the whole page or export.
    """
    ours, others = [], collections.Counter[str]()
    for p in session.scalars(select(Participant).where(Participant.assignment.is_not(None))
                             .order_by(Participant.participant_index, Participant.id)):
        assigned = p.assignment or {}
        name, sha = assigned.get("protocol"), str(assigned.get("protocol_sha256", ""))
        if name == protocol.name and sha == protocol.sha256:
            ours.append(p)
        else:
            others[f"{name} (sha256 {sha[:12]})"] += 1
    return ours, dict(others)


def flow_of(protocol: Protocol, participant: Participant) -> ParticipantFlow:
    if participant.assignment is None:
        raise ParticipantNotFound("this participant was not enrolled in a study")
    return ParticipantFlow(protocol=protocol, assignment=Assignment.from_dict(participant.assignment))


def load(session: Session, protocol: Protocol, *, token: str) -> Loaded:
    participant = session.scalars(select(Participant).where(Participant.token == token)).one_or_none()
    if participant is None:
        raise ParticipantNotFound("no participant with this link")
    return load_participant(session, protocol, participant)


def load_participant(session: Session, protocol: Protocol, participant: Participant,
                     events: list[ParticipantEvent] | None = None) -> Loaded:
    if events is None:
        events = list(session.scalars(select(ParticipantEvent).where(ParticipantEvent.participant_id == participant.id)
                                      .order_by(ParticipantEvent.seq)))
    flow = flow_of(protocol, participant)
    position = flow.resume(e.event for e in events)
    return Loaded(participant=participant, events=events, flow=flow, position=position)


class FoldCache:
    """Positions already folded, per participant: the log is append-only, so a request reads and replays
    only the events stored since (a state poll otherwise replays a hundred events every time)."""

    def __init__(self, protocol: Protocol) -> None:
        self.protocol = protocol
        self._by_id: dict[int, tuple[tuple[ParticipantEvent, ...], ParticipantFlow, Position]] = {}
        self._lock = threading.Lock()

    def load(self, session: Session, *, token: str) -> Loaded:
        participant = session.scalars(select(Participant).where(Participant.token == token)).one_or_none()
        if participant is None:
            raise ParticipantNotFound("no participant with this link")
        return self.load_participant(session, participant)

    def load_participant(self, session: Session, participant: Participant) -> Loaded:
        with self._lock:
            cached = self._by_id.get(participant.id)
        if cached is None:
            flow = flow_of(self.protocol, participant)
            known: tuple[ParticipantEvent, ...] = ()
            position = flow.start()
        else:
            known, flow, position = cached
        new = list(session.scalars(select(ParticipantEvent)
                                   .where(ParticipantEvent.participant_id == participant.id,
                                          ParticipantEvent.seq >= len(known))
                                   .order_by(ParticipantEvent.seq)))
        for row in new:
            if row.seq != len(known):
                raise F.FlowError(f"participant {participant.id}'s stored events skip from {len(known)} to {row.seq}")
            try:
                position = flow.advance(position, F.Event.from_dict(row.event))
            except (F.FlowError, F.AnswerError) as exc:
                raise F.FlowError(f"stored event {row.seq} ({row.kind}) cannot be replayed: {exc}") from exc
            known = (*known, row)
        if new or cached is None:
            session.expunge_all()  # the cached rows outlive this session
            with self._lock:
                self._by_id[participant.id] = (known, flow, position)
        return Loaded(participant=participant, events=list(known), flow=flow, position=position)


def _append(session: Session, loaded: Loaded, event: F.Event, *, round_id: int | None = None) -> Position:
    """Check ``event`` where the participant is and store it; raises FlowError / AnswerError."""
    position = loaded.flow.advance(loaded.position, event)
    row = ParticipantEvent(participant_id=loaded.participant.id, seq=len(loaded.events), kind=event.kind.value,
                           event=event.to_dict(), round_id=round_id, created_at=utcnow())
    session.add(row)
    session.flush()
    loaded.events.append(row)
    return position


def _last_start(events: list[ParticipantEvent]) -> ParticipantEvent | None:
    for row in reversed(events):
        if row.kind in (EventKind.START_ROUND.value, EventKind.START_TUTORIAL.value):
            return row
    return None


class StudyService:
    """What the participant and admin routes call; one per app."""

    def __init__(self, *, protocol: Protocol, agents: AgentTable, db: Database, games: GameManager) -> None:
        self.protocol = protocol
        self.agents = agents
        self.db = db
        self.games = games
        self.folds = FoldCache(protocol)
        self._settling: set[asyncio.Task[Any]] = set()
        self._starting: dict[str, tuple[asyncio.Lock, list[int]]] = {}  # token -> (lock, [users])

    # -- enrolment ------------------------------------------------------------------------------

    async def enrol(self, external_ids: list[str | None]) -> list[Participant]:
        """New participants with the next indices, each with their assignment drawn and stored."""
        self.agents.check_complete()
        protocol = self.protocol

        def apply(session: Session) -> list[Participant]:
            top = session.scalar(select(func.max(Participant.participant_index))
                                 .where(Participant.protocol == protocol.name))
            start = 0 if top is None else top + 1
            made = []
            for offset, external_id in enumerate(external_ids):
                index = start + offset
                row = Participant(code=f"P{secrets.token_hex(6)}", external_id=external_id,
                                  token=secrets.token_urlsafe(TOKEN_BYTES), participant_index=index,
                                  protocol=protocol.name, protocol_sha256=protocol.sha256,
                                  assignment=assignment_dict(protocol, participant_index=index),
                                  completion_code=completion_code(), meta={})
                session.add(row)
                made.append(row)
            session.flush()
            return made

        made = await self.db.write(apply)
        log.info("enrolled participants %s", ", ".join(str(p.participant_index) for p in made))
        return made

    # -- state ----------------------------------------------------------------------------------

    async def state(self, token: str) -> dict[str, Any]:
        loaded, view = await run_in_threadpool(self._read_view, token)
        if await self._settle_if_gone(loaded):
            loaded, view = await run_in_threadpool(self._read_view, token)
        return view

    def _read(self, token: str) -> Loaded:
        with self.db.sessions() as session:
            return self.folds.load(session, token=token)

    def _read_view(self, token: str) -> tuple[Loaded, dict[str, Any]]:
        with self.db.sessions() as session:
            loaded = self.folds.load(session, token=token)
            return loaded, self.view(session, loaded)

    def view(self, session: Session, loaded: Loaded) -> dict[str, Any]:
        """``public_view`` plus the server's fields (docs/participant_api.md)."""
        position = loaded.position
        out = {**loaded.flow.public_view(position), "title": self.protocol.title}
        start = _last_start(loaded.events)
        if position.stage is Stage.PLAYING and start is not None and start.round_id is not None:
            live = self.games.get(start.round_id)
            out["game"] = {"game_id": start.round_id,
                           "ws_path": live.ws_path if live is not None else f"/ws/games/{start.round_id}",
                           "connectable": live is not None and live.phase is Phase.WAITING}
        if position.stage is Stage.DONE:
            out["completion_code"] = loaded.participant.completion_code
        last = self._last_round(session, loaded.events)
        if last is not None:
            out["last_round"] = last
        return out

    def _last_round(self, session: Session, events: list[ParticipantEvent]) -> dict[str, Any] | None:
        started: int | None = None
        settled: tuple[int, int | None] | None = None
        for row in events:
            if row.kind == EventKind.START_ROUND.value:
                started = row.round_id
            elif row.kind in (EventKind.FINISH_ROUND.value, EventKind.INTERRUPT_ROUND.value):
                settled = (int(row.event["round"]), started)
        if settled is None:
            return None
        index, round_id = settled
        game = session.get(Round, round_id) if round_id is not None else None
        return {"index": index, "status": game.status if game is not None else "interrupted",
                "score": (game.final_score or 0.0) if game is not None else 0.0}

    async def _settle_if_gone(self, loaded: Loaded) -> bool:
        """A participant playing a game this process does not run: settle it from the round's row."""
        if loaded.position.stage not in (Stage.PLAYING, Stage.TUTORIAL):
            return False
        start = _last_start(loaded.events)
        if start is None or start.round_id is None or self.games.get(start.round_id) is not None:
            return False

        def status_of() -> str:
            with self.db.sessions() as session:
                row = session.get(Round, start.round_id)
                return row.status if row is not None else RoundStatus.INTERRUPTED.value

        status = await run_in_threadpool(status_of)
        if not RoundStatus(status).final:  # left running by a process that is gone
            status = RoundStatus.INTERRUPTED.value
        return await self._settle(loaded.participant.id, start.round_id, status)

    # -- transitions ----------------------------------------------------------------------------

    async def transition(self, token: str, event: F.Event) -> dict[str, Any]:
        """Store one participant-driven event (consent, questionnaire, withdraw); returns the new state."""

        def apply(session: Session) -> tuple[dict[str, Any], int | None]:
            loaded = self.folds.load(session, token=token)
            before = _last_start(loaded.events)
            playing = loaded.position.stage in (Stage.PLAYING, Stage.TUTORIAL)
            position = _append(session, loaded, event)
            if event.kind is EventKind.SUBMIT_QUESTIONNAIRE:
                assert event.layout is not None and event.answers is not None
                answers = F.validate_answers(self.protocol, event.answers,
                                             labels=loaded.flow.rated_labels(event.layout, loaded.position))
                session.add(QuestionnaireAnswer(
                    participant_id=loaded.participant.id, layout=event.layout,
                    layout_position=loaded.flow.assignment.layout_order.index(event.layout),
                    answers={"labels": list(answers.labels),
                             "ratings": {k: dict(v) for k, v in answers.ratings.items()},
                             "preference": answers.preference, "free_text": answers.free_text},
                    submitted_at=loaded.events[-1].created_at))
            stop = before.round_id if playing and before is not None else None
            now = Loaded(participant=loaded.participant, events=loaded.events, flow=loaded.flow, position=position)
            return self.view(session, now), stop

        view, stop = await self.db.write(apply)
        if stop is not None and event.kind is EventKind.WITHDRAW:
            self._stop_game(stop, "the participant withdrew")
        return view

    @contextlib.asynccontextmanager
    async def _one_start_at_a_time(self, token: str) -> AsyncIterator[None]:
        """Two overlapping starts for one participant (a second tab, a client retry) would both pass the
        flow's check and make two games of one round: the second waits, then is refused by the flow.
        The lock is dropped when nobody holds or waits for it (links that never exist leave nothing)."""
        lock, users = self._starting.setdefault(token, (asyncio.Lock(), [0]))
        users[0] += 1
        try:
            async with lock:
                yield
        finally:
            users[0] -= 1
            if not users[0]:
                del self._starting[token]

    async def start_tutorial(self, token: str) -> dict[str, Any]:
        async with self._one_start_at_a_time(token):
            return await self._start_tutorial(token)

    async def _start_tutorial(self, token: str) -> dict[str, Any]:
        loaded = await run_in_threadpool(self._read, token)
        loaded.flow.advance(loaded.position, F.start_tutorial())  # refuse early, before making a game
        previous = _last_start(loaded.events)
        if previous is not None and previous.round_id is not None:
            self._stop_game(previous.round_id, "the practice was restarted")
        t = self.protocol.tutorial
        agent = self.agents.get(t.partner, t.layout)
        game = await self._create(loaded, layout=t.layout, agent=agent, seat=0, steps=t.steps, label=TUTORIAL_LABEL,
                                  colour=TUTORIAL_COLOUR, seed=self._seed(loaded, 10_000, 0),
                                  meta={"kind": "tutorial", "participant_index": loaded.participant.participant_index})
        await self._record_start(token, F.start_tutorial(), game)
        return {"game_id": game.round_id, "ws_path": game.ws_path, "kind": "tutorial", "round": None}

    async def start_round(self, token: str, index: int) -> dict[str, Any]:
        async with self._one_start_at_a_time(token):
            return await self._start_round(token, index)

    async def _start_round(self, token: str, index: int) -> dict[str, Any]:
        loaded = await run_in_threadpool(self._read, token)
        if await self._settle_if_gone(loaded):
            loaded = await run_in_threadpool(self._read, token)
        position = loaded.flow.advance(loaded.position, F.start_round(index))  # FlowError if not next
        r = position.round
        assert r is not None
        agent = self.agents.get(r.agent, r.layout)
        meta = {"kind": "round", "participant_index": loaded.participant.participant_index, "round_index": r.index,
                "attempt": position.attempt, "agent": r.agent, "agent_label": r.label, "agent_colour": r.colour,
                "layout_position": r.layout_position, "repeat": r.repeat}
        game = await self._create(loaded, layout=r.layout, agent=agent, seat=r.seat, steps=self.protocol.round_steps,
                                  label=r.label, colour=r.colour, seed=self._seed(loaded, r.index, position.attempt),
                                  meta=meta)
        view = await self._record_start(token, F.start_round(index), game)
        return {"game_id": game.round_id, "ws_path": game.ws_path, "kind": "round",
                "round": view.get("round")}

    def _seed(self, loaded: Loaded, round_index: int, attempt: int) -> int:
        base = loaded.flow.assignment.seed * 1_000_003 + (loaded.participant.participant_index or 0) * 100_003
        return (base + round_index * 101 + attempt) % (2**31 - 1)

    async def _create(self, loaded: Loaded, *, layout: str, agent: str, seat: int, steps: int, label: str,
                      colour: str, seed: int, meta: dict[str, Any]) -> GameSession:
        colours = (HUMAN_COLOUR, colour) if seat == 0 else (colour, HUMAN_COLOUR)
        participant_id = loaded.participant.id
        return await self.games.create(layout=layout, agent=agent, human_seat=seat, seed=seed, rules="paper",
                                       tick_ms=float(self.protocol.tick_ms), round_steps=steps,
                                       participant_id=participant_id, agent_label=label, colours=colours, meta=meta,
                                       on_end=lambda game: self._game_ended(participant_id, game))

    async def _record_start(self, token: str, event: F.Event, game: GameSession) -> dict[str, Any]:
        def apply(session: Session) -> dict[str, Any]:
            loaded = self.folds.load(session, token=token)
            position = _append(session, loaded, event, round_id=game.round_id)
            now = Loaded(participant=loaded.participant, events=loaded.events, flow=loaded.flow, position=position)
            return self.view(session, now)

        try:
            return await self.db.write(apply)
        except BaseException:
            game.request_stop(RoundStatus.ABANDONED, "the start was refused")
            raise

    def _stop_game(self, round_id: int, detail: str) -> None:
        live = self.games.get(round_id)
        if live is not None:
            live.request_stop(RoundStatus.ABANDONED, detail)

    # -- rounds ending --------------------------------------------------------------------------

    def _game_ended(self, participant_id: int, game: GameSession) -> None:
        """The game's ``on_end`` (on the event loop): settle the participant's round in the background."""
        task = asyncio.get_running_loop().create_task(self._settle(participant_id, game.round_id, game.status.value))
        self._settling.add(task)
        task.add_done_callback(self._settling.discard)

    async def _settle(self, participant_id: int, round_id: int, status: str) -> bool:
        """Record how the game ``round_id`` ended, if it is still the participant's current one."""

        def apply(session: Session) -> bool:
            participant = session.get(Participant, participant_id)
            if participant is None:
                return False
            loaded = self.folds.load_participant(session, participant)
            start = _last_start(loaded.events)
            if start is None or start.round_id != round_id:
                return False  # an older game (a restarted practice, a refused start): nothing to settle
            stage, completed = loaded.position.stage, status == RoundStatus.COMPLETED.value
            if stage is Stage.PLAYING and start.kind == EventKind.START_ROUND.value:
                k = int(start.event["round"])
                _append(session, loaded, F.finish_round(k) if completed else F.interrupt_round(k))
                return True
            if stage is Stage.TUTORIAL and start.kind == EventKind.START_TUTORIAL.value and completed:
                _append(session, loaded, F.finish_tutorial())
                return True
            return False

        try:
            return await self.db.write(apply)
        except Exception:
            log.exception("could not settle game %d of participant %d", round_id, participant_id)
            return False

    async def drain(self) -> None:
        """Wait for the settling writes in flight (shutdown)."""
        if self._settling:
            await asyncio.gather(*self._settling, return_exceptions=True)
