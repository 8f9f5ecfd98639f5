"""A realistic synthetic study export, for tests and demos of ``study.analysis``.

Synthetic participants follow the real machinery: each is assigned by ``study.counterbalance`` and
walks through ``study.flow`` (so interrupted rounds are replayed or skipped by the protocol's rule
and questionnaires fall where the server would put them). Scores and answers are drawn from
per-agent distributions with a participant effect shared across agents, so paired tests have the
structure real data has. Only the study tables are written (participants, assignments, rounds,
questionnaires); steps.csv and human_ai_trials.csv need played games and come from the server.

    python -m study.synthetic OUT [--participants 20] [--protocol study/protocols/paper.toml] [--seed 0]
"""

from __future__ import annotations

import argparse
import random
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np

from study import flow
from study.counterbalance import RoundAssignment, assign
from study.export_schema import (
    ASSIGNMENTS,
    PARTICIPANTS,
    QUESTIONNAIRES,
    ROUNDS,
    assignment_rows,
    participant_row,
    questionnaire_rows,
    write_csv,
)
from study.flow import ParticipantFlow, Stage
from study.protocol import PAPER_PROTOCOL, Protocol, load_protocol

SOUP_REWARD = 20.0
START = datetime(2026, 1, 5, 9, 0, tzinfo=UTC)


@dataclass(frozen=True)
class AgentModel:
    """How synthetic participants fare with one agent."""

    soups: Mapping[str, float]
    """Mean soups delivered in a full round, per layout."""
    default_soups: float
    """Mean soups on a layout not in ``soups``."""
    quality: float
    """Mean questionnaire rating as a fraction of the scale (0 lowest point, 1 highest)."""


# Loosely after the paper's human study: E3T ahead of MEP on every layout, both above self-play.
DEFAULT_MODELS: dict[str, AgentModel] = {
    "e3t": AgentModel(soups={"cramped_room": 8.0, "asymmetric_advantages": 10.0, "coordination_ring": 6.5,
                             "forced_coordination": 4.5, "counter_circuit": 4.5}, default_soups=6.0, quality=0.72),
    "mep": AgentModel(soups={"cramped_room": 7.0, "asymmetric_advantages": 8.5, "coordination_ring": 5.0,
                             "forced_coordination": 3.5, "counter_circuit": 3.5}, default_soups=5.0, quality=0.55),
    "sp": AgentModel(soups={"cramped_room": 6.0, "asymmetric_advantages": 6.5, "coordination_ring": 3.5,
                            "forced_coordination": 2.0, "counter_circuit": 2.0}, default_soups=4.0, quality=0.40),
}
FALLBACK_MODEL = AgentModel(soups={}, default_soups=5.0, quality=0.5)
COMMENTS = ("It kept getting in my way.", "Very helpful, it brought dishes.", "Hard to tell them apart.",
            "It waited for me at the pot.")


@dataclass(frozen=True)
class SyntheticExport:
    """What ``generate_export`` wrote."""

    export_dir: Path
    paths: tuple[Path, ...]
    n_participants: int


def generate_export(*, out_dir: str | Path, protocol: Protocol | None = None, n_participants: int = 20,
                    seed: int = 0, models: Mapping[str, AgentModel] | None = None,
                    disconnect_rate: float = 0.02, dropout_rate: float = 0.0) -> SyntheticExport:
    """Write participants, assignments, rounds and questionnaires CSVs of a synthetic study into ``out_dir``.

    ``disconnect_rate`` is the chance that a round attempt is cut short; ``dropout_rate`` the chance
    that a participant withdraws at a random round.
    """
    protocol = protocol or load_protocol()
    models = {**DEFAULT_MODELS, **(models or {})}
    rng = np.random.default_rng(seed)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tables: dict[str, list[dict[str, Any]]] = {"participants": [], "assignments": [], "rounds": [],
                                               "questionnaires": []}
    for index in range(n_participants):
        _participant(protocol, index, rng, models, disconnect_rate, dropout_rate, tables)
    paths = tuple(write_csv(table, table.to_frame(tables[table.name]), out / table.filename)
                  for table in (PARTICIPANTS, ASSIGNMENTS, ROUNDS, QUESTIONNAIRES))
    return SyntheticExport(export_dir=out, paths=paths, n_participants=n_participants)


def _participant(protocol: Protocol, index: int, rng: np.random.Generator, models: Mapping[str, AgentModel],
                 disconnect_rate: float, dropout_rate: float, tables: dict[str, list[dict[str, Any]]]) -> None:
    assignment = assign(protocol, participant_index=index)
    participant = ParticipantFlow(protocol=protocol, assignment=assignment)
    pid = f"P{index + 1:03d}"
    skill = float(rng.lognormal(0.0, 0.25))
    bias = float(rng.normal(0.0, 0.08))
    drop_at = int(rng.integers(len(assignment.rounds))) if rng.random() < dropout_rate else None
    clock = START + timedelta(hours=index)
    enrolled_at = _iso(clock)
    clock += timedelta(minutes=1)
    consented_at = _iso(clock)
    position = participant.resume([flow.consent(), flow.start_tutorial()])
    clock += timedelta(minutes=2)
    position = participant.advance(position, flow.finish_tutorial())
    interrupted = 0
    performance: dict[str, list[float]] = {}
    tables["assignments"] += assignment_rows(participant_id=pid, assignment=assignment)
    while position.stage not in flow.TERMINAL_STAGES:
        if position.stage is Stage.BETWEEN_ROUNDS:
            r = position.round
            assert r is not None
            attempt = position.attempt
            if drop_at is not None and r.index == drop_at:
                position = participant.advance(position, flow.withdraw())
                break
            position = participant.advance(position, flow.start_round(r.index))
            cut = rng.random() < disconnect_rate
            row = _round_row(protocol, pid, r, attempt, clock, rng, models, skill, cut)
            tables["rounds"].append(row)
            clock += timedelta(seconds=row["steps_played"] * protocol.tick_ms / 1000 + 8)
            if cut:
                interrupted += 1
                position = participant.advance(position, flow.interrupt_round(r.index))
            else:
                mean = _mean_soups(models, r.agent, r.layout)
                performance.setdefault(r.label, []).append(row["soups"] / max(mean, 0.5) - 1.0)
                position = participant.advance(position, flow.finish_round(r.index))
        elif position.stage is Stage.QUESTIONNAIRE:
            assert position.layout is not None
            layout = position.layout
            labels = participant.rated_labels(layout, position)
            raw = _answers(protocol, labels, assignment.labels(), models, bias, performance, rng)
            answers = flow.validate_answers(protocol, raw, labels=labels)
            clock += timedelta(seconds=50)
            tables["questionnaires"] += questionnaire_rows(protocol=protocol, participant_id=pid,
                                                           assignment=assignment, layout=layout, answers=answers,
                                                           submitted_at=_iso(clock))
            position = participant.advance(position, flow.submit_questionnaire(layout, raw))
            performance = {}
        else:  # pragma: no cover - the loop only meets the stages above
            raise AssertionError(position.stage)
    tables["participants"].append(participant_row(protocol=protocol, participant_id=pid, assignment=assignment,
                                                  position=position, external_id="", enrolled_at=enrolled_at,
                                                  consented_at=consented_at, finished_at=_iso(clock),
                                                  rounds_interrupted=interrupted))


def _mean_soups(models: Mapping[str, AgentModel], agent: str, layout: str) -> float:
    model = models.get(agent, FALLBACK_MODEL)
    return model.soups.get(layout, model.default_soups)


def _round_row(protocol: Protocol, pid: str, r: RoundAssignment, attempt: int, start: datetime,
               rng: np.random.Generator, models: Mapping[str, AgentModel], skill: float, cut: bool) -> dict[str, Any]:
    steps = int(rng.integers(1, protocol.round_steps)) if cut else protocol.round_steps
    learning = 0.9 + 0.2 * r.layout_position / max(len(protocol.layouts) - 1, 1)  # later layouts go better
    rate = _mean_soups(models, r.agent, r.layout) * skill * learning * steps / protocol.round_steps
    soups = int(rng.poisson(max(rate, 0.0)))
    lateness = float(abs(rng.normal(1.5, 0.7)))
    return {"participant_id": pid, "round_index": r.index, "attempt": attempt, "layout": r.layout,
            "layout_position": r.layout_position, "agent": r.agent, "agent_label": r.label,
            "agent_colour": r.colour, "agent_checkpoint": f"{r.agent}-{r.layout}", "agent_algorithm": r.agent,
            "repeat": r.repeat, "seat": r.seat, "rules": "paper", "game_seed": int(rng.integers(2**31)),
            "tick_ms": float(protocol.tick_ms), "round_steps": protocol.round_steps,
            "status": "disconnected" if cut else "completed",
            "end_detail": "the participant's connection closed" if cut else "", "started_at": _iso(start),
            "ended_at": _iso(start + timedelta(seconds=steps * protocol.tick_ms / 1000)), "steps_played": steps,
            "score": SOUP_REWARD * soups, "soups": soups, "mean_lateness_ms": round(lateness, 3),
            "max_lateness_ms": round(lateness + float(rng.exponential(6.0)), 3), "final_state": ""}


def _answers(protocol: Protocol, labels: Sequence[str], label_of: Mapping[str, str],
             models: Mapping[str, AgentModel], bias: float, performance: Mapping[str, list[float]],
             rng: np.random.Generator) -> dict[str, Any]:
    agent_of = {label: agent for agent, label in label_of.items()}
    q = protocol.questionnaire
    latent = {label: models.get(agent_of[label], FALLBACK_MODEL).quality + bias
              + 0.15 * float(np.mean(performance.get(label, [0.0]))) for label in labels}
    answers: dict[str, Any] = {}
    for item in q.likert:
        answers[item.id] = {label: int(np.clip(round(1 + (latent[label] + rng.normal(0, 0.12)) * (item.scale - 1)),
                                               1, item.scale)) for label in labels}
    if q.preference is not None and len(labels) > 1:
        if q.preference.allow_no_preference and rng.random() < 0.1:
            answers[q.preference.id] = None
        else:
            noisy = {label: latent[label] + rng.normal(0, 0.25) for label in labels}
            answers[q.preference.id] = max(labels, key=lambda label: noisy[label])
    if q.free_text is not None and rng.random() < 0.2:
        answers[q.free_text.id] = str(rng.choice(COMMENTS))
    return answers


def bot_answers(questionnaire: Mapping[str, Any], *, rng: random.Random) -> dict[str, Any]:
    """Random valid answers to a questionnaire as ``ParticipantFlow.public_view`` shows it (for headless bots)."""
    labels = [agent["label"] for agent in questionnaire["agents"]]
    answers: dict[str, Any] = {}
    for item in questionnaire["items"]:
        if item["kind"] == "likert":
            answers[item["id"]] = {label: rng.randint(1, item["scale"]) for label in labels}
        elif item["kind"] == "preference":
            answers[item["id"]] = rng.choice(item["choices"])
        elif item["kind"] == "free_text" and item["required"]:
            answers[item["id"]] = "bot"
    return answers


def _iso(moment: datetime) -> str:
    return moment.astimezone(UTC).strftime("%Y-%m-%dT%H:%M:%S.") + f"{moment.microsecond // 1000:03d}Z"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m study.synthetic", description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="folder to write the CSVs into")
    parser.add_argument("--participants", type=int, default=20)
    parser.add_argument("--protocol", type=Path, default=PAPER_PROTOCOL)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--disconnect-rate", type=float, default=0.02)
    parser.add_argument("--dropout-rate", type=float, default=0.0)
    args = parser.parse_args(argv)
    if args.participants < 1 or not (0 <= args.disconnect_rate < 1) or not (0 <= args.dropout_rate <= 1):
        parser.error("--participants must be >= 1, --disconnect-rate in [0, 1) and --dropout-rate in [0, 1]")
    made = generate_export(out_dir=args.out, protocol=load_protocol(args.protocol), n_participants=args.participants,
                           seed=args.seed, disconnect_rate=args.disconnect_rate, dropout_rate=args.dropout_rate)
    print(f"wrote {', '.join(p.name for p in made.paths)} for {made.n_participants} participants to {made.export_dir}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
