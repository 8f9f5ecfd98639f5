"""The CSV exports of a study: every table's columns, in order, with a dtype and one line of meaning.

The server writes these files (``e3t-study export --out DIR`` and the admin page) and
``study.analysis`` reads them, so this module is the contract between the two. Every table that
mentions an agent carries the true agent name next to the blinded label the participant saw.
Times are ISO 8601 UTC strings (``2026-01-31T09:00:00.000Z``) in the study tables and Unix seconds
(float) in the per-step tables, where they are used for arithmetic.

To keep exports byte-stable for a fixed database, write rows in a fixed order (participant index,
round index, attempt, step) with ``write_csv``; large tables (steps) may be written in chunks with
``write_csv(..., append=True)``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import pandas as pd

from study.counterbalance import Assignment
from study.flow import Answers, Position
from study.protocol import Protocol

DType = Literal["int64", "Int64", "float64", "bool", "boolean", "string"]
"""pandas dtypes: "Int64" and "boolean" are nullable (empty in the CSV), "string" may be empty."""


class ExportError(ValueError):
    """An export file that is missing or does not have the columns of its table."""


@dataclass(frozen=True)
class Column:
    name: str
    dtype: DType
    doc: str


@dataclass(frozen=True)
class Table:
    """One exported CSV file."""

    name: str
    filename: str
    doc: str
    columns: tuple[Column, ...]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.columns)

    def dtypes(self) -> dict[str, str]:
        return {c.name: c.dtype for c in self.columns}

    def to_frame(self, rows: Iterable[Mapping[str, Any]]) -> pd.DataFrame:
        """Rows (dicts with exactly this table's columns) as a DataFrame in column order and dtypes."""
        records = list(rows)
        for i, row in enumerate(records):
            if set(row) != set(self.names):
                missing = sorted(set(self.names) - set(row))
                extra = sorted(set(row) - set(self.names))
                raise ExportError(f"{self.filename} row {i}: missing columns {missing}, unknown columns {extra}")
        frame = pd.DataFrame.from_records(records, columns=list(self.names))
        return frame.astype(self.dtypes()) if records else _empty(self)

    def read(self, export_dir: str | Path) -> pd.DataFrame:
        """Read this table from an export folder, refusing a missing file or missing columns."""
        path = Path(export_dir) / self.filename
        if not path.is_file():
            raise ExportError(f"{path}: the {self.name} export is missing (expected in {Path(export_dir)}: "
                              f"{self.filename})")
        try:
            header = list(pd.read_csv(path, nrows=0).columns)
        except UnicodeDecodeError as exc:
            raise ExportError(f"{path}: not UTF-8 text ({exc})") from exc
        except (pd.errors.EmptyDataError, pd.errors.ParserError) as exc:
            raise ExportError(f"{path}: not a CSV file with a header row ({exc})") from exc
        missing = [c for c in self.names if c not in header]
        if missing:
            raise ExportError(f"{path}: lacks the columns {', '.join(missing)} of the {self.name} table")
        try:
            frame = pd.read_csv(path, dtype=self.dtypes(), keep_default_na=False,
                                na_values={c.name: [""] for c in self.columns if c.dtype != "string"})
        except (ValueError, TypeError) as exc:
            raise ExportError(f"{path}: a value does not fit its column's type ({exc})") from exc
        return frame[list(self.names) + [c for c in header if c not in self.names]]


def write_csv(table: Table, frame: pd.DataFrame, path: str | Path, *, append: bool = False) -> Path:
    """Write a table's frame with fixed formatting, so a fixed database always gives the same bytes."""
    if list(frame.columns) != list(table.names):
        raise ExportError(f"{table.filename}: columns {list(frame.columns)} are not the table's {list(table.names)}")
    path = Path(path)
    frame.to_csv(path, index=False, lineterminator="\n", mode="a" if append else "w",
                 header=not append, na_rep="")
    return path


def _empty(table: Table) -> pd.DataFrame:
    return pd.DataFrame({c.name: pd.Series([], dtype=c.dtype) for c in table.columns})


def _c(name: str, dtype: DType, doc: str) -> Column:
    return Column(name=name, dtype=dtype, doc=doc)


_PARTICIPANT = _c("participant_id", "string", "Opaque participant code (never the secret link token).")
_ROUND = _c("round_index", "int64", "0-based position of the round in the participant's session.")
_AGENT = _c("agent", "string", "True (unblinded) agent name, e.g. e3t or mep.")
_LABEL = _c("agent_label", "string", "Blinded label the participant saw, e.g. Agent A.")

PARTICIPANTS = Table(name="participants", filename="participants.csv", doc="One row per enrolled participant.",
                     columns=(
    _PARTICIPANT,
    _c("participant_index", "int64", "0-based enrolment order; the index the counterbalancing used."),
    _c("external_id", "string", "External id given at enrolment (e.g. a Prolific id); empty if none."),
    _c("protocol", "string", "Name of the protocol the participant ran under."),
    _c("protocol_sha256", "string", "SHA-256 of that protocol file."),
    _c("counterbalance_seed", "int64", "Seed of the participant's counterbalanced assignment."),
    _c("stage", "string", "Flow stage at export time (enrolled ... done, or withdrawn)."),
    _c("enrolled_at", "string", "When the participant was enrolled (ISO 8601 UTC)."),
    _c("consented_at", "string", "When they consented; empty if they have not."),
    _c("finished_at", "string", "When they reached done or withdrew; empty otherwise."),
    _c("rounds_completed", "int64", "Rounds played to the end."),
    _c("rounds_skipped", "int64", "Rounds given up under the disconnect rule."),
    _c("rounds_interrupted", "int64", "Round attempts that did not complete (disconnect, server stop, ...)."),
    _c("questionnaires_submitted", "int64", "Per-layout questionnaires submitted."),
))

ASSIGNMENTS = Table(name="assignments", filename="assignments.csv",
                    doc="One row per planned round of every participant, as stored at enrolment.", columns=(
    _PARTICIPANT,
    _c("participant_index", "int64", "Counterbalancing index of the participant."),
    _c("protocol", "string", "Protocol name."),
    _c("scheme", "string", "Counterbalancing scheme (balanced_latin_square or random)."),
    _c("seed", "int64", "Counterbalancing seed."),
    _c("block_size", "int64", "Participants per full block of the design."),
    _ROUND,
    _c("layout", "string", "Layout of the round."),
    _c("layout_position", "int64", "0-based position of the layout in the participant's layout order."),
    _AGENT,
    _LABEL,
    _c("agent_colour", "string", "Colour of the agent as shown (#rrggbb)."),
    _c("repeat", "int64", "0-based repeat of this (agent, layout) for the participant."),
    _c("seat", "int64", "Player index (0 or 1) the human controls."),
))

ROUND_STATUSES: tuple[str, ...] = ("created", "running", "completed", "disconnected", "abandoned", "interrupted",
                                   "storage_error", "error")
"""The server's round statuses (``server.models.RoundStatus``); only "completed" rounds are scored."""

ROUNDS = Table(name="rounds", filename="rounds.csv",
               doc="One row per round attempt (a replayed round has several).", columns=(
    _PARTICIPANT,
    _ROUND,
    _c("attempt", "int64", "1-based attempt of the round."),
    _c("layout", "string", "Layout played."),
    _c("layout_position", "int64", "0-based position of the layout in the participant's order."),
    _AGENT,
    _LABEL,
    _c("agent_colour", "string", "Colour of the agent as shown (#rrggbb)."),
    _c("agent_checkpoint", "string", "Checkpoint the server resolved the agent to for this layout."),
    _c("agent_algorithm", "string", "Training algorithm of that checkpoint (e3t, mep, sp, ...)."),
    _c("repeat", "int64", "0-based repeat of this (agent, layout)."),
    _c("seat", "int64", "Player index (0 or 1) the human controlled."),
    _c("rules", "string", "Game rules the round ran under (paper or overcooked-ai)."),
    _c("game_seed", "int64", "Seed of the round's game (agent sampling)."),
    _c("tick_ms", "float64", "Tick length in ms."),
    _c("round_steps", "int64", "Steps the round would last if played to the end."),
    _c("status", "string", "How the attempt ended: completed, or disconnected, abandoned, interrupted, error, ..."),
    _c("end_detail", "string", "The server's note on why a round ended early; empty if completed."),
    _c("started_at", "string", "First tick (ISO 8601 UTC); empty if it never started."),
    _c("ended_at", "string", "When the attempt ended (ISO 8601 UTC); empty if still running."),
    _c("steps_played", "int64", "Steps recorded in steps.csv for this attempt."),
    _c("score", "float64", "Sparse team reward of the attempt (20 per delivered soup)."),
    _c("soups", "int64", "Soups delivered."),
    _c("mean_lateness_ms", "float64", "Mean lateness of the ticks against their schedule, in ms."),
    _c("max_lateness_ms", "float64", "Largest tick lateness, in ms."),
    _c("final_state", "string", "State after the last step, as JSON of OvercookedState.to_dict()."),
))

STEPS = Table(name="steps", filename="steps.csv",
              doc="One row per played tick; the state after step t is the state of step t + 1 (or the round's "
                  "final_state).", columns=(
    _PARTICIPANT,
    _ROUND,
    _c("attempt", "int64", "1-based attempt of the round."),
    _c("layout", "string", "Layout played."),
    _AGENT,
    _LABEL,
    _c("seat", "int64", "Player index the human controlled; action_{seat} is the human's."),
    _c("step", "int64", "0-based step within the attempt."),
    _c("state", "string", "State before the step, as JSON of OvercookedState.to_dict()."),
    _c("action_0", "int64", "Player 0's action index (0 N, 1 S, 2 E, 3 W, 4 stay, 5 interact)."),
    _c("action_1", "int64", "Player 1's action index."),
    _c("reward_0", "float64", "Sparse reward earned by player 0 in the step (20 per soup delivered)."),
    _c("reward_1", "float64", "Sparse reward earned by player 1."),
    _c("potting_0", "int64", "Onions player 0 put into a pot (shaped reward 3 each)."),
    _c("dish_pickup_0", "int64", "Useful dish pickups by player 0 (shaped reward 3)."),
    _c("soup_pickup_0", "int64", "Soup pickups by player 0 (shaped reward 5)."),
    _c("potting_1", "int64", "Onions player 1 put into a pot."),
    _c("dish_pickup_1", "int64", "Useful dish pickups by player 1."),
    _c("soup_pickup_1", "int64", "Soup pickups by player 1."),
    _c("score", "float64", "Cumulative sparse team reward of the attempt after this step."),
    _c("server_time", "float64", "Unix time (s) at which the step was applied."),
    _c("lateness_ms", "float64", "How late the tick ran against its schedule, in ms."),
    _c("human_seq", "Int64", "Client sequence number of the applied key press; empty if none (stay)."),
    _c("human_client_time", "float64", "The applied press's client timestamp (ms); empty if none."),
    _c("human_received_at", "float64", "Unix time (s) the applied press arrived at the server; empty if none."),
))

QUESTIONNAIRES = Table(name="questionnaires", filename="questionnaires.csv",
                       doc="One row per answer: a Likert rating per agent, the preference, the free text.", columns=(
    _PARTICIPANT,
    _c("layout", "string", "Layout the questionnaire was about."),
    _c("layout_position", "int64", "0-based position of that layout in the participant's order."),
    _c("item_id", "string", "Questionnaire item id from the protocol."),
    _c("kind", "string", "likert, preference or free_text."),
    _c("agent", "string", "Rated agent (likert) or preferred agent (preference); empty for free text or "
                          "no preference."),
    _c("agent_label", "string", "Blinded label of that agent as the participant saw it."),
    _c("rating", "Int64", "Likert rating, 1..scale; empty for other kinds."),
    _c("scale", "Int64", "Number of points of the Likert item; empty for other kinds."),
    _c("text", "string", "Free-text answer; empty for other kinds."),
    _c("submitted_at", "string", "When the questionnaire was submitted (ISO 8601 UTC)."),
))

# The 2019 human-human trials' frame (clean_train_trials.pickle in overcooked-ai 1.1.0), column for column.
TRIALS_2019_COLUMNS: tuple[Column, ...] = (
    _c("Unnamed: 0", "int64", "Row number in this file (the 2019 frame's saved index)."),
    _c("Unnamed: 0.1", "int64", "Row number in this file (the 2019 frame's second saved index)."),
    _c("cur_gameloop", "float64", "0-based step within the round."),
    _c("datetime", "float64", "Unix time of the step in milliseconds."),
    _c("is_leader", "bool", "Always True (in 2019 the row's worker led the pair; here the human)."),
    _c("joint_action", "string", "Both actions in the 2019 form, e.g. \"[[0, -1], 'INTERACT']\" ([0, 0] is stay)."),
    _c("layout", "string", "Grid rows as a Python list literal, start cells marked 1 and 2."),
    _c("layout_name", "string", "Layout in 2019 naming (random0 = forced_coordination, random3 = counter_circuit)."),
    _c("next_state", "string", "State after the step as a Python dict literal in the 2019 format."),
    _c("reward", "float64", "Sparse reward on the browser game's scale (5 per soup)."),
    _c("round_num", "float64", "0-based round index in the participant's session."),
    _c("round_type", "string", "Always main (the tutorial is not exported)."),
    _c("score", "float64", "Cumulative reward on the browser scale (5 per soup) after the step."),
    _c("state", "string", "State before the step as a Python dict literal in the 2019 format."),
    _c("time_elapsed", "float64", "Seconds since the round's first tick."),
    _c("time_left", "float64", "Seconds left in the round (steps left x tick)."),
    _c("is_wait", "bool", "Both players stayed ([0, 0] and [0, 0])."),
    _c("completed", "bool", "The round was played to the end (not interrupted)."),
    _c("run", "string", "Protocol name of the study the row comes from."),
    _c("workerid_num", "int64", "Participant index."),
    _c("reward_norm", "float64", "Sparse reward on the engine's scale (20 per soup)."),
    _c("cur_gameloop_total", "int64", "Steps played in the round."),
    _c("reward_norm_total", "float64", "Total sparse reward of the round on the engine's scale."),
)

HUMAN_AI_TRIALS = Table(name="human_ai_trials", filename="human_ai_trials.csv",
                        doc="Human-AI transitions shaped like the 2019 human trials (for BC), then five more "
                            "columns that say which player was the human.", columns=TRIALS_2019_COLUMNS + (
    _PARTICIPANT,
    _c("attempt", "int64", "1-based attempt of the round."),
    _AGENT,
    _LABEL,
    _c("human_player", "int64", "Player index (0 or 1) of the human; the other player is the agent."),
))

TABLES: dict[str, Table] = {t.name: t for t in (PARTICIPANTS, ASSIGNMENTS, ROUNDS, STEPS, QUESTIONNAIRES,
                                                HUMAN_AI_TRIALS)}


def assignment_rows(*, participant_id: str, assignment: Assignment) -> list[dict[str, Any]]:
    """The assignments.csv rows of one participant."""
    return [{"participant_id": participant_id, "participant_index": assignment.participant_index,
             "protocol": assignment.protocol, "scheme": assignment.scheme, "seed": assignment.seed,
             "block_size": assignment.block_size, "round_index": r.index, "layout": r.layout,
             "layout_position": r.layout_position, "agent": r.agent, "agent_label": r.label,
             "agent_colour": r.colour, "repeat": r.repeat, "seat": r.seat} for r in assignment.rounds]


def questionnaire_rows(*, protocol: Protocol, participant_id: str, assignment: Assignment, layout: str,
                       answers: Answers, submitted_at: str) -> list[dict[str, Any]]:
    """The questionnaires.csv rows of one validated submission, with the labels unblinded."""
    agent_of = {label: agent for agent, label in assignment.labels().items()}
    position = assignment.layout_order.index(layout)
    base = {"participant_id": participant_id, "layout": layout, "layout_position": position,
            "submitted_at": submitted_at, "rating": None, "scale": None, "text": ""}
    rows: list[dict[str, Any]] = []
    for item in protocol.questionnaire.likert:
        for label, rating in answers.ratings[item.id].items():
            rows.append({**base, "item_id": item.id, "kind": "likert", "agent": agent_of[label],
                         "agent_label": label, "rating": rating, "scale": item.scale})
    pq = protocol.questionnaire.preference
    if pq is not None and len(answers.labels) > 1:
        chosen = answers.preference
        rows.append({**base, "item_id": pq.id, "kind": "preference",
                     "agent": agent_of[chosen] if chosen is not None else "", "agent_label": chosen or ""})
    ft = protocol.questionnaire.free_text
    if ft is not None and answers.free_text:
        rows.append({**base, "item_id": ft.id, "kind": "free_text", "agent": "", "agent_label": "",
                     "text": answers.free_text})
    return rows


def participant_row(*, protocol: Protocol, participant_id: str, assignment: Assignment, position: Position,
                    external_id: str, enrolled_at: str, consented_at: str, finished_at: str,
                    rounds_interrupted: int) -> dict[str, Any]:
    """The participants.csv row of one participant, with progress taken from their flow position."""
    return {"participant_id": participant_id, "participant_index": assignment.participant_index,
            "external_id": external_id, "protocol": protocol.name, "protocol_sha256": protocol.sha256,
            "counterbalance_seed": assignment.seed, "stage": position.stage.value, "enrolled_at": enrolled_at,
            "consented_at": consented_at, "finished_at": finished_at,
            "rounds_completed": position.rounds_completed, "rounds_skipped": position.rounds_skipped,
            "rounds_interrupted": rounds_interrupted, "questionnaires_submitted": len(position.questionnaires)}
