"""The participant API on a real server: the flow's order is enforced, reloads resume, answers are checked,
and a participant's link reaches their own session only (docs/participant_api.md)."""

from __future__ import annotations

import io
import json
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import httpx
import pandas as pd
import pytest
from sqlalchemy import create_engine, func, select
from sqlalchemy.orm import Session
from websockets.asyncio.client import connect

from server.models import Participant as ParticipantRow
from server.models import ParticipantEvent, QuestionnaireAnswer, Round, Step
from server.protocol import ReadyMessage
from tests.server.study_utils import ADMIN, Participant, enrol, in_thread, study_settings
from tests.server.utils import live_server


@pytest.fixture(scope="module")
def server(tmp_path_factory) -> Any:
    url = f"sqlite:///{tmp_path_factory.mktemp('api') / 'study.db'}"
    with live_server(study_settings(url, round_steps=20, tick_ms=10)) as base:
        yield base, url


def _events(url: str) -> int:
    engine = create_engine(url)
    try:
        with Session(engine) as session:
            return int(session.scalar(select(func.count()).select_from(ParticipantEvent)) or 0)
    finally:
        engine.dispose()


def _play(base: str, ws_path: str, *, close_after: int | None = None) -> str:
    """Connect, send ready, and read until round_end (or close after ``close_after`` states)."""

    async def go() -> str:
        async with connect(base.replace("http", "ws", 1) + ws_path) as ws:
            await ws.send(ReadyMessage().model_dump_json())
            states = 0
            async for raw in ws:
                message = json.loads(raw)
                if message["type"] == "state":
                    states += 1
                    if close_after is not None and states >= close_after:
                        return "closed"
                elif message["type"] == "round_end":
                    return str(message["reason"])
        return "no round_end"

    return in_thread(go)


def _wait_stage(p: Participant, stage: str, timeout_s: float = 10.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        state = p.state()
        if state["stage"] == stage:
            return state
        time.sleep(0.02)
    raise AssertionError(f"not {stage} within {timeout_s} s: {p.state()}")


def _to_rounds(base: str, p: Participant) -> dict[str, Any]:
    assert p.post("consent", {"agree": True}).status_code == 200
    ticket = p.post("tutorial/start").json()
    assert _play(base, ticket["ws_path"]) == "completed"
    return _wait_stage(p, "between_rounds")


def test_an_unknown_link_is_not_found(server):
    base, _ = server
    response = httpx.get(f"{base}/api/participant/not-a-token/state")
    assert response.status_code == 404 and response.json()["detail"] == "no participant with this link"
    assert httpx.post(f"{base}/api/participant/not-a-token/consent", json={"agree": True}).status_code == 404


def test_links_are_long_random_and_the_state_shows_only_blinded_labels(server):
    base, _ = server
    made = enrol(base, count=3)
    tokens = [m["token"] for m in made]
    assert len(set(tokens)) == 3 and all(len(t) >= 32 for t in tokens)
    state = Participant(base, tokens[0]).state()
    assert state["stage"] == "enrolled" and state["title"] == "Cooking with AI partners"
    assert "consent_text" in state and "completion_code" not in state
    text = json.dumps(state)
    assert "random" not in text and "stay" not in text  # the short protocol's true agent names


def test_illegal_transitions_are_refused_with_a_clear_error_and_nothing_is_stored(server):
    base, url = server
    p = Participant(base, enrol(base)[0]["token"])
    before = _events(url)
    skip = p.post("rounds/0/start")
    assert skip.status_code == 409 and "start_round" in skip.json()["detail"]
    tutorial = p.post("tutorial/start")
    assert tutorial.status_code == 409 and "start_tutorial" in tutorial.json()["detail"]
    late = p.post("questionnaire", {"layout": "cramped_room", "answers": {}})
    assert late.status_code == 409
    assert p.post("consent", {"agree": False}).status_code == 422
    assert _events(url) == before and p.state()["stage"] == "enrolled"
    assert p.post("consent", {"agree": True}).json()["stage"] == "consented"
    again = p.post("consent", {"agree": True})
    assert again.status_code == 409 and "consent" in again.json()["detail"]


def test_a_participant_cannot_skip_ahead_to_a_later_round(server):
    base, _ = server
    p = Participant(base, enrol(base)[0]["token"])
    state = _to_rounds(base, p)
    assert state["round"]["index"] == 0
    ahead = p.post("rounds/1/start")
    assert ahead.status_code == 409 and "round 0 is next" in ahead.json()["detail"]
    assert p.state()["stage"] == "between_rounds"


def test_a_reload_before_connecting_resumes_the_same_game_and_a_dropped_round_is_replayed(server):
    base, _ = server
    p = Participant(base, enrol(base)[0]["token"])
    _to_rounds(base, p)
    ticket = p.post("rounds/0/start").json()
    assert ticket["kind"] == "round" and ticket["round"]["index"] == 0
    reloaded = p.state()  # the page reloads between "start" and connecting: the same game, still connectable
    assert reloaded["stage"] == "playing"
    assert reloaded["game"] == {"game_id": ticket["game_id"], "ws_path": ticket["ws_path"], "connectable": True}
    assert _play(base, ticket["ws_path"], close_after=3) == "closed"  # the connection drops mid-round
    state = _wait_stage(p, "between_rounds")
    assert state["round"]["index"] == 0 and state["round"]["attempt"] == 2  # the protocol's rule: replay
    assert state["last_round"]["index"] == 0 and state["last_round"]["status"] == "disconnected"
    assert Participant(base, p.api.rsplit("/", 1)[-1]).state() == state  # a second reload lands in the same place
    second = p.post("rounds/0/start").json()
    assert _play(base, second["ws_path"]) == "completed"
    assert _wait_stage(p, "between_rounds")["round"]["index"] == 1


def test_overlapping_starts_of_one_round_make_one_game_and_the_others_are_refused(server):
    """A second tab or a client retry: without a lock per participant both passed the flow's check and the
    export got two rows for one (round, attempt)."""
    base, url = server
    p = Participant(base, enrol(base)[0]["token"])
    _to_rounds(base, p)
    with ThreadPoolExecutor(max_workers=4) as pool:
        responses = list(pool.map(lambda _: p.post("rounds/0/start"), range(4)))
    codes = sorted(r.status_code for r in responses)
    assert codes == [200, 409, 409, 409], [r.text for r in responses]
    game_id = next(r for r in responses if r.status_code == 200).json()["game_id"]
    engine = create_engine(url)
    with Session(engine) as session:
        token = p.api.rsplit("/", 1)[-1]
        pid = session.scalar(select(ParticipantRow.id).where(ParticipantRow.token == token))
        games = session.scalars(select(Round.id).where(Round.participant_id == pid)).all()
    assert len(games) == 2 and game_id in games  # the practice and the one round

    # A game whose start was refused anyway (its start event not written, e.g. the database failed then)
    # repeats the round and attempt of the game that followed it: the exports leave it out.
    assert _play(base, next(r for r in responses if r.status_code == 200).json()["ws_path"]) == "completed"
    with Session(engine) as session, session.begin():
        real = session.get(Round, game_id)
        columns = {c.key: getattr(real, c.key) for c in Round.__table__.columns if c.key != "id"}
        phantom = Round(**{**columns, "status": "abandoned", "end_detail": "the start was refused"})
        session.add(phantom)
        session.flush()
        first = session.scalars(select(Step).where(Step.round_id == game_id, Step.timestep == 0)).one()
        session.add(Step(**{**{c.key: getattr(first, c.key) for c in Step.__table__.columns}, "round_id": phantom.id}))
        code = session.scalar(select(ParticipantRow.code).where(ParticipantRow.id == pid))
    engine.dispose()
    exported = {}
    for name in ("rounds", "steps", "human_ai_trials"):
        response = httpx.get(f"{base}/api/admin/exports/{name}.csv", auth=ADMIN, timeout=60)
        assert response.status_code == 200 and response.text.count("\n") > 1, (name, response.text[-300:])
        exported[name] = pd.read_csv(io.StringIO(response.text))
    rounds = exported["rounds"][exported["rounds"]["participant_id"] == code]
    assert rounds[["round_index", "attempt", "status"]].values.tolist() == [[0, 1, "completed"]]
    steps = exported["steps"][exported["steps"]["participant_id"] == code]
    assert len(steps) == 20 and steps["step"].is_unique


def test_the_questionnaire_refuses_a_missing_or_out_of_range_answer_and_keeps_nothing(server):
    base, url = server
    p = Participant(base, enrol(base)[0]["token"])
    state = _to_rounds(base, p)
    for _ in range(2):
        ticket = p.post(f"rounds/{state['round']['index']}/start").json()
        assert _play(base, ticket["ws_path"]) == "completed"
        state = _wait_stage(p, "questionnaire" if state["round"]["index"] == 1 else "between_rounds")
    q = state["questionnaire"]
    labels = [a["label"] for a in q["agents"]]
    good = {"intelligence": {lab: 4 for lab in labels}, "coordination": {lab: 3 for lab in labels},
            "preference": labels[0], "comments": None}
    missing = {k: v for k, v in good.items() if k != "coordination"}
    out_of_range = {**good, "intelligence": {labels[0]: 9, labels[1]: 2}}
    before = _events(url)
    r1 = p.post("questionnaire", {"layout": q["layout"], "answers": missing})
    assert r1.status_code == 422 and r1.json()["detail"] == "item 'coordination' is missing"
    r2 = p.post("questionnaire", {"layout": q["layout"], "answers": out_of_range})
    assert r2.status_code == 422 and "out of range 1..5" in r2.json()["detail"]
    r3 = p.post("questionnaire", {"layout": "counter_circuit", "answers": good})
    assert r3.status_code == 409
    assert _events(url) == before and p.state()["stage"] == "questionnaire"
    done = p.post("questionnaire", {"layout": q["layout"], "answers": good}).json()
    assert done["stage"] == "done" and done["completion_code"].startswith("E3T-")
    engine = create_engine(url)
    with Session(engine) as session:
        assert session.scalar(select(func.count()).select_from(QuestionnaireAnswer)) >= 1
    engine.dispose()


def test_one_participant_cannot_read_or_act_on_another_participants_session(server):
    base, _ = server
    a, b = (Participant(base, m["token"]) for m in enrol(base, count=2))
    _to_rounds(base, a)
    before_b = b.state()
    ticket = a.post("rounds/0/start").json()
    # Every call carries its own token only: acting with A's link changes A alone.
    assert b.state() == before_b and b.post("rounds/0/start").status_code == 409
    assert a.state()["game"]["game_id"] == ticket["game_id"]
    assert "game" not in b.state()
    # A participant's token is not another's: a near miss of B's token (its last character changed) is unknown.
    near_miss = b.api[:-1] + ("y" if b.api.endswith("x") else "x")
    assert httpx.get(f"{near_miss}/state").status_code == 404
    assert a.post("withdraw").json()["stage"] == "withdrawn"
    assert a.post("consent", {"agree": True}).status_code == 409
    assert b.state()["stage"] == before_b["stage"]


def test_a_round_cut_short_by_a_server_restart_is_replayed_after_it(sqlite_url):
    settings = study_settings(sqlite_url, round_steps=300, tick_ms=10)  # 3 s: the restart comes first
    with live_server(settings) as base:
        p = Participant(base, enrol(base)[0]["token"])
        _to_rounds(base, p)
        ticket = p.post("rounds/0/start").json()
        assert p.state()["game"]["game_id"] == ticket["game_id"]
    with live_server(settings) as base:  # the same database, a new process
        again = Participant(base, p.api.rsplit("/", 1)[-1]).state()
        assert again["stage"] == "between_rounds"
        assert again["round"]["index"] == 0 and again["round"]["attempt"] == 2
        assert again["last_round"]["status"] in ("interrupted", "abandoned")


def test_withdrawing_mid_round_ends_the_game_and_the_session(server):
    base, _ = server
    [enrolled] = enrol(base)
    p = Participant(base, enrolled["token"])
    _to_rounds(base, p)
    ticket = p.post("rounds/0/start").json()
    assert p.post("withdraw").json()["stage"] == "withdrawn"
    deadline = time.monotonic() + 10
    while httpx.get(f"{base}/api/games/{ticket['game_id']}").json()["status"] in ("created", "running"):
        assert time.monotonic() < deadline, "the withdrawn participant's game kept going"
        time.sleep(0.05)
    state = p.state()
    assert state["stage"] == "withdrawn" and "game" not in state
    assert p.post("rounds/0/start").status_code == 409
    exported = httpx.get(f"{base}/api/admin/exports/participants.csv", auth=ADMIN, timeout=60)
    row = pd.read_csv(io.StringIO(exported.text)).set_index("participant_index").loc[enrolled["index"]]
    assert row["stage"] == "withdrawn" and row["rounds_completed"] == 0 and row["rounds_interrupted"] == 1


def test_starts_for_one_link_take_turns_and_its_lock_is_dropped_once_nobody_holds_or_waits_for_it():
    import asyncio
    from types import SimpleNamespace

    from server.flow_service import StudyService

    service = SimpleNamespace(_starting={})
    order: list[str] = []

    async def start(name: str, pause: float) -> None:
        async with StudyService._one_start_at_a_time(service, "tok"):  # type: ignore[arg-type]
            order.append(f"{name} in")
            await asyncio.sleep(pause)
            order.append(f"{name} out")

    async def scenario() -> dict:
        await asyncio.gather(start("a", 0.05), start("b", 0.0))
        return service._starting

    assert asyncio.run(scenario()) == {}  # a flood of made-up links leaves nothing behind
    assert order == ["a in", "a out", "b in", "b out"]
