"""The study database: participants, rounds, steps and game events (SQLAlchemy 2 typed models).

Kept general on purpose: the participant flow, questionnaires and counterbalancing of the
study protocol add their own tables (and columns through a new migration) on top of these.
"""

from __future__ import annotations

import datetime as dt
import enum
from typing import Any

from sqlalchemy import (
    JSON,
    DateTime,
    Double,
    ForeignKey,
    Index,
    Integer,
    SmallInteger,
    String,
    UniqueConstraint,
    func,
)
from sqlalchemy.dialects.postgresql import JSONB
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

JSONType = JSON().with_variant(JSONB(), "postgresql")


def utcnow() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


class Base(DeclarativeBase):
    type_annotation_map = {dict[str, Any]: JSONType, list[Any]: JSONType}


class RoundStatus(enum.StrEnum):
    """Where a round is; every status after RUNNING is final and says how it ended."""

    CREATED = "created"  # row exists, nobody connected yet
    RUNNING = "running"  # ticking
    COMPLETED = "completed"  # all steps played
    DISCONNECTED = "disconnected"  # the client went away mid-round
    ABANDONED = "abandoned"  # connected but never sent 'ready', or never connected
    INTERRUPTED = "interrupted"  # the server stopped (shutdown or crash) mid-round
    STORAGE_ERROR = "storage_error"  # the database fell too far behind; ended rather than lose steps
    ERROR = "error"  # a bug or an agent failure; the detail is in end_detail

    @property
    def final(self) -> bool:
        return self not in (RoundStatus.CREATED, RoundStatus.RUNNING)


class Participant(Base):
    __tablename__ = "participants"
    __table_args__ = (UniqueConstraint("token", name="uq_participants_token"),
                      UniqueConstraint("completion_code", name="uq_participants_completion_code"),
                      UniqueConstraint("protocol", "participant_index", name="uq_participants_protocol_index"))

    id: Mapped[int] = mapped_column(primary_key=True)
    code: Mapped[str] = mapped_column(String(64), unique=True)  # the participant's link/code
    external_id: Mapped[str | None] = mapped_column(String(128), index=True)  # e.g. a Prolific id
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=utcnow, server_default=func.now())
    meta: Mapped[dict[str, Any]] = mapped_column(default=dict)
    # The study flow (migration 0002); empty for rows made outside it.
    token: Mapped[str | None] = mapped_column(String(64))  # the secret of the link /p/{token}
    participant_index: Mapped[int | None] = mapped_column(Integer)  # enrolment order: the counterbalancing index
    protocol: Mapped[str | None] = mapped_column(String(128))
    protocol_sha256: Mapped[str | None] = mapped_column(String(64))
    assignment: Mapped[dict[str, Any] | None] = mapped_column()  # study.counterbalance.Assignment.to_dict()
    completion_code: Mapped[str | None] = mapped_column(String(32))

    rounds: Mapped[list[Round]] = relationship(back_populates="participant")


class Round(Base):
    """One game: a layout, an agent in one seat, a human (or bot) in the other."""

    __tablename__ = "rounds"

    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int | None] = mapped_column(ForeignKey("participants.id"), index=True)
    layout: Mapped[str] = mapped_column(String(64))
    agent_name: Mapped[str] = mapped_column(String(128))
    agent_algorithm: Mapped[str] = mapped_column(String(32))
    agent_info: Mapped[dict[str, Any]] = mapped_column(default=dict)  # the policy's header, unblinded
    human_seat: Mapped[int] = mapped_column(SmallInteger)  # 0 or 1; the agent plays 1 - human_seat
    seed: Mapped[int] = mapped_column(Integer)
    tick_ms: Mapped[float] = mapped_column(Double)
    round_steps: Mapped[int] = mapped_column(Integer)
    rules: Mapped[str] = mapped_column(String(32))
    status: Mapped[str] = mapped_column(String(32), default=RoundStatus.CREATED.value, index=True)
    end_detail: Mapped[str | None] = mapped_column(String(1000))
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=utcnow, server_default=func.now())
    started_at: Mapped[dt.datetime | None] = mapped_column(DateTime(timezone=True))
    ended_at: Mapped[dt.datetime | None] = mapped_column(DateTime(timezone=True))
    steps_played: Mapped[int] = mapped_column(Integer, default=0)
    final_score: Mapped[float | None] = mapped_column(Double)
    final_state: Mapped[dict[str, Any] | None] = mapped_column()  # the state after the last step
    meta: Mapped[dict[str, Any]] = mapped_column(default=dict)  # what the study flow wants to keep

    participant: Mapped[Participant | None] = relationship(back_populates="rounds")


class Step(Base):
    """One tick of one round: the state the joint action was applied to, and what came of it."""

    __tablename__ = "steps"

    round_id: Mapped[int] = mapped_column(ForeignKey("rounds.id", ondelete="CASCADE"), primary_key=True)
    timestep: Mapped[int] = mapped_column(Integer, primary_key=True)  # 0..round_steps-1
    state: Mapped[dict[str, Any]] = mapped_column()  # overcooked-ai OvercookedState.to_dict() before the step
    action_0: Mapped[int] = mapped_column(SmallInteger)  # player 0's action (0..5)
    action_1: Mapped[int] = mapped_column(SmallInteger)
    reward_0: Mapped[float] = mapped_column(Double)  # sparse (delivery) reward earned by player 0
    reward_1: Mapped[float] = mapped_column(Double)
    events: Mapped[list[Any]] = mapped_column()  # [[potting, useful_dish_pickup, soup_pickup]] per player
    score: Mapped[float] = mapped_column(Double)  # team score after this step
    server_time: Mapped[float] = mapped_column(Double)  # unix seconds when the step was applied
    lateness_ms: Mapped[float] = mapped_column(Double)  # how late the tick ran against its schedule
    human_seq: Mapped[int | None] = mapped_column(Integer)  # client sequence number of the applied key press
    human_client_time: Mapped[float | None] = mapped_column(Double)  # the press's client timestamp (ms)
    human_received_at: Mapped[float | None] = mapped_column(Double)  # unix seconds the press arrived


class GameEvent(Base):
    """Anything worth keeping that is not a step: protocol errors, dropped key presses, connections."""

    __tablename__ = "game_events"
    __table_args__ = (Index("ix_game_events_round_kind", "round_id", "kind"),
                      UniqueConstraint("event_key", name="uq_game_events_event_key"))

    id: Mapped[int] = mapped_column(primary_key=True)
    round_id: Mapped[int | None] = mapped_column(ForeignKey("rounds.id", ondelete="CASCADE"))
    kind: Mapped[str] = mapped_column(String(32))
    timestep: Mapped[int | None] = mapped_column(Integer)
    server_time: Mapped[float] = mapped_column(Double)
    detail: Mapped[dict[str, Any]] = mapped_column(default=dict)
    event_key: Mapped[str | None] = mapped_column(String(32))
    """Random, drawn when the event is queued: a retried write skips the events it already stored (none
    on rows from before migration 0003)."""


class ParticipantEvent(Base):
    """One accepted transition of a participant's flow (``study.flow.Event.to_dict()``), in order."""

    __tablename__ = "participant_events"
    __table_args__ = (UniqueConstraint("participant_id", "seq", name="uq_participant_events_seq"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id", ondelete="CASCADE"), index=True)
    seq: Mapped[int] = mapped_column(Integer)  # 0, 1, 2, ... per participant: two writers cannot both append
    kind: Mapped[str] = mapped_column(String(32))
    event: Mapped[dict[str, Any]] = mapped_column()
    round_id: Mapped[int | None] = mapped_column(ForeignKey("rounds.id"))  # the game a start_* event created
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class QuestionnaireAnswer(Base):
    """One validated questionnaire submission, keyed by blinded label as the participant answered."""

    __tablename__ = "questionnaire_answers"
    __table_args__ = (UniqueConstraint("participant_id", "layout", name="uq_questionnaire_answers_layout"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id", ondelete="CASCADE"), index=True)
    layout: Mapped[str] = mapped_column(String(64))
    layout_position: Mapped[int] = mapped_column(Integer)
    answers: Mapped[dict[str, Any]] = mapped_column()  # {labels, ratings, preference, free_text}
    submitted_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
