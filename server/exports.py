"""The study's CSV exports (``study.export_schema``), from the database, as chunks of text.

One generator per table yields the file's text in pieces (the header first), in a fixed order
(participant index, round, attempt, step) with fixed formatting, so a fixed database always
gives the same bytes, whether the admin page streams it or ``e3t-study export`` writes it.
Every table names agents by their true name beside the label the participant saw.
"""

from __future__ import annotations

import io
import json
import logging
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from server.flow_service import Loaded, iso, load_participant, study_participants
from server.models import ParticipantEvent, QuestionnaireAnswer, Round, RoundStatus, Step
from study import export_schema as S
from study.flow import Answers, EventKind
from study.protocol import Protocol
from study.trials import trials_frame

EXPORT_ORDER: tuple[str, ...] = ("participants", "assignments", "rounds", "steps", "questionnaires",
                                 "human_ai_trials")
SOUP_REWARD = 20.0
log = logging.getLogger(__name__)


def csv_text(table: S.Table, rows: list[dict[str, Any]] | pd.DataFrame, *, header: bool) -> str:
    """Rows as CSV text formatted exactly as ``study.export_schema.write_csv`` writes a file."""
    frame = rows if isinstance(rows, pd.DataFrame) else table.to_frame(rows)
    if list(frame.columns) != list(table.names):
        raise S.ExportError(f"{table.filename}: columns {list(frame.columns)} are not {list(table.names)}")
    buffer = io.StringIO()
    frame.to_csv(buffer, index=False, lineterminator="\n", header=header, na_rep="")
    return buffer.getvalue()


def _json(value: Any) -> str:
    return "" if value is None else json.dumps(value, sort_keys=True, separators=(",", ":"))


@dataclass(frozen=True)
class _Study:
    """Everything about the study's participants that several tables need, read once."""

    loaded: list[Loaded]
    rounds: dict[int, list[Round]]
    """participant id -> the study rounds (not the practice) their flow recorded a start of, by round index
    and attempt. A game whose start was refused (its event never written) is left out: it may repeat the
    round index and attempt of the one that followed it."""


def _read_study(session: Session, protocol: Protocol) -> _Study:
    participants, others = study_participants(session, protocol)
    if others:
        log.warning("exporting the %d participants of protocol %r (sha256 %s) only; also in the database: %s",
                    len(participants), protocol.name, protocol.sha256[:12],
                    ", ".join(f"{n} under {k}" for k, n in others.items()))
    events: dict[int, list[ParticipantEvent]] = {p.id: [] for p in participants}
    for row in session.scalars(select(ParticipantEvent).order_by(ParticipantEvent.participant_id,
                                                                 ParticipantEvent.seq)):
        if row.participant_id in events:
            events[row.participant_id].append(row)
    loaded = [load_participant(session, protocol, p, events[p.id]) for p in participants]
    rounds: dict[int, list[Round]] = {p.id: [] for p in participants}
    started = {p.id: {e.round_id for e in events[p.id] if e.round_id is not None} for p in participants}
    for game in session.scalars(select(Round).where(Round.participant_id.is_not(None)).order_by(Round.id)):
        pid = game.participant_id
        if pid in rounds and game.meta.get("kind") == "round" and game.id in started[pid]:
            rounds[pid].append(game)
    for games in rounds.values():
        games.sort(key=lambda g: (int(g.meta["round_index"]), int(g.meta["attempt"]), g.id))
    return _Study(loaded=loaded, rounds=rounds)


def _event_time(loaded: Loaded, *kinds: EventKind) -> str:
    values = {k.value for k in kinds}
    for row in loaded.events:
        if row.kind in values:
            return iso(row.created_at)
    return ""


def participant_rows(study: _Study, protocol: Protocol) -> list[dict[str, Any]]:
    rows = []
    for item in study.loaded:
        p = item.participant
        interrupted = sum(RoundStatus(g.status).final and g.status != RoundStatus.COMPLETED
                          for g in study.rounds[p.id])  # also the attempt a withdrawal ends
        finished = ""
        if item.position.stage.value in ("done", "withdrawn"):
            finished = iso(item.events[-1].created_at) if item.events else ""
        rows.append(S.participant_row(protocol=protocol, participant_id=p.code, assignment=item.flow.assignment,
                                      position=item.position, external_id=p.external_id or "",
                                      enrolled_at=iso(p.created_at),
                                      consented_at=_event_time(item, EventKind.CONSENT), finished_at=finished,
                                      rounds_interrupted=interrupted))
    return rows


def _lateness(session: Session) -> dict[int, tuple[float, float]]:
    query = select(Step.round_id, func.avg(Step.lateness_ms), func.max(Step.lateness_ms)).group_by(Step.round_id)
    return {int(rid): (float(mean), float(top)) for rid, mean, top in session.execute(query)}


def round_rows(study: _Study, lateness: dict[int, tuple[float, float]]) -> list[dict[str, Any]]:
    rows = []
    for item in study.loaded:
        for game in study.rounds[item.participant.id]:
            meta = game.meta
            score = float(game.final_score or 0.0)
            mean, top = lateness.get(game.id, (float("nan"), float("nan")))
            rows.append({
                "participant_id": item.participant.code, "round_index": int(meta["round_index"]),
                "attempt": int(meta["attempt"]), "layout": game.layout,
                "layout_position": int(meta["layout_position"]), "agent": meta["agent"],
                "agent_label": meta["agent_label"], "agent_colour": meta["agent_colour"],
                "agent_checkpoint": game.agent_name, "agent_algorithm": game.agent_algorithm,
                "repeat": int(meta["repeat"]), "seat": int(game.human_seat), "rules": game.rules,
                "game_seed": int(game.seed), "tick_ms": float(game.tick_ms), "round_steps": int(game.round_steps),
                "status": game.status,
                "end_detail": "" if game.status == RoundStatus.COMPLETED.value else (game.end_detail or ""),
                "started_at": iso(game.started_at), "ended_at": iso(game.ended_at),
                "steps_played": int(game.steps_played), "score": score, "soups": int(round(score / SOUP_REWARD)),
                "mean_lateness_ms": mean, "max_lateness_ms": top, "final_state": _json(game.final_state)})
    return rows


def _step_rows(session: Session, code: str, game: Round) -> list[dict[str, Any]]:
    meta = game.meta
    rows = []
    for s in session.scalars(select(Step).where(Step.round_id == game.id).order_by(Step.timestep)):
        (p0, d0, s0), (p1, d1, s1) = s.events
        rows.append({
            "participant_id": code, "round_index": int(meta["round_index"]), "attempt": int(meta["attempt"]),
            "layout": game.layout, "agent": meta["agent"], "agent_label": meta["agent_label"],
            "seat": int(game.human_seat), "step": int(s.timestep), "state": _json(s.state),
            "action_0": int(s.action_0), "action_1": int(s.action_1), "reward_0": float(s.reward_0),
            "reward_1": float(s.reward_1), "potting_0": int(p0), "dish_pickup_0": int(d0), "soup_pickup_0": int(s0),
            "potting_1": int(p1), "dish_pickup_1": int(d1), "soup_pickup_1": int(s1), "score": float(s.score),
            "server_time": float(s.server_time), "lateness_ms": float(s.lateness_ms), "human_seq": s.human_seq,
            "human_client_time": s.human_client_time, "human_received_at": s.human_received_at})
    return rows


def questionnaire_rows(session: Session, study: _Study, protocol: Protocol) -> list[dict[str, Any]]:
    by_participant: dict[int, list[QuestionnaireAnswer]] = {}
    for row in session.scalars(select(QuestionnaireAnswer).order_by(QuestionnaireAnswer.participant_id,
                                                                     QuestionnaireAnswer.layout_position)):
        by_participant.setdefault(row.participant_id, []).append(row)
    rows: list[dict[str, Any]] = []
    for item in study.loaded:
        for stored in by_participant.get(item.participant.id, []):
            a = stored.answers
            answers = Answers(labels=tuple(a["labels"]), ratings=a["ratings"], preference=a["preference"],
                              free_text=a["free_text"])
            rows.extend(S.questionnaire_rows(protocol=protocol, participant_id=item.participant.code,
                                             assignment=item.flow.assignment, layout=stored.layout, answers=answers,
                                             submitted_at=iso(stored.submitted_at)))
    return rows


def _chunks(name: str, session: Session, protocol: Protocol) -> Iterator[str]:
    study = _read_study(session, protocol)
    if name == "participants":
        yield csv_text(S.PARTICIPANTS, participant_rows(study, protocol), header=True)
    elif name == "assignments":
        rows = [r for item in study.loaded
                for r in S.assignment_rows(participant_id=item.participant.code, assignment=item.flow.assignment)]
        yield csv_text(S.ASSIGNMENTS, rows, header=True)
    elif name == "rounds":
        yield csv_text(S.ROUNDS, round_rows(study, _lateness(session)), header=True)
    elif name == "steps":
        yield csv_text(S.STEPS, [], header=True)
        for item in study.loaded:
            for game in study.rounds[item.participant.id]:
                rows = _step_rows(session, item.participant.code, game)
                if rows:
                    yield csv_text(S.STEPS, rows, header=False)
    elif name == "questionnaires":
        yield csv_text(S.QUESTIONNAIRES, questionnaire_rows(session, study, protocol), header=True)
    elif name == "human_ai_trials":
        yield csv_text(S.HUMAN_AI_TRIALS, [], header=True)
        lateness = _lateness(session)
        offset = 0
        for item in study.loaded:
            games = study.rounds[item.participant.id]
            steps = [r for game in games for r in _step_rows(session, item.participant.code, game)]
            if not steps:
                continue
            one = _Study(loaded=[item], rounds={item.participant.id: games})
            frame = trials_frame(participants=S.PARTICIPANTS.to_frame(participant_rows(one, protocol)),
                                 rounds=S.ROUNDS.to_frame(round_rows(one, lateness)),
                                 steps=S.STEPS.to_frame(steps), row_offset=offset)
            offset += len(frame)
            yield csv_text(S.HUMAN_AI_TRIALS, frame, header=False)
    else:
        raise KeyError(f"no export {name!r}; exports: {', '.join(EXPORT_ORDER)}")


@contextmanager
def _snapshot(sessions: sessionmaker[Session]) -> Iterator[Session]:
    """A session that reads the database as it was when it began, on PostgreSQL (REPEATABLE READ).

    READ COMMITTED, the default, would let rounds that start or end during an export show up half-way.
    SQLite's readers see each statement's latest commit.
    """
    with sessions() as session:
        if session.get_bind().dialect.name == "postgresql":
            session.connection(execution_options={"isolation_level": "REPEATABLE READ"})
        yield session


def export_chunks(name: str, sessions: sessionmaker[Session], protocol: Protocol) -> Iterator[str]:
    """The CSV text of one table, in pieces, read in one ``_snapshot``: a table downloaded while the
    study runs is as the database was when the download began."""
    if name not in EXPORT_ORDER:
        raise KeyError(f"no export {name!r}; exports: {', '.join(EXPORT_ORDER)}")
    with _snapshot(sessions) as session:
        yield from _chunks(name, session, protocol)


def write_exports(out_dir: str | Path, sessions: sessionmaker[Session], protocol: Protocol,
                  *, progress: Callable[[Path], None] | None = None) -> list[Path]:
    """Every table into ``out_dir`` (``e3t-study export``); the same bytes as the admin downloads.

    All the tables are read in one ``_snapshot``, so on PostgreSQL they agree with each other even
    while the study runs (no steps of a round that rounds.csv still lists as running).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    with _snapshot(sessions) as session:
        for name in EXPORT_ORDER:
            path = out / S.TABLES[name].filename
            with path.open("w", encoding="utf-8", newline="") as f:
                for chunk in _chunks(name, session, protocol):
                    f.write(chunk)
            paths.append(path)
            if progress is not None:
                progress(path)
    return paths
