"""The researcher's side: login (hashed password, cookie flags, CSRF), refusals without credentials,
enrolment, agent resolution, and the CSV exports (byte-stable, the schema's columns, true agent names)."""

from __future__ import annotations

import io
from typing import Any

import httpx
import pandas as pd
import pytest
from fastapi.testclient import TestClient

from agents.policy import PolicyInfo
from server.app import create_app
from server.auth import AdminAuth, hash_password, verify_password
from server.registry import AgentRegistry
from server.study_agents import MissingAgent, resolve_agents
from study import export_schema as S
from study.protocol import PAPER_PROTOCOL, load_protocol
from tests.server.study_utils import ADMIN, SHORT_PROTOCOL, bots, enrol, study_settings
from tests.server.utils import FakePolicy, live_server

ADMIN_ENDPOINTS = [("GET", "/api/admin/session"), ("GET", "/api/admin/participants"),
                   ("POST", "/api/admin/participants"), ("GET", "/api/admin/exports"),
                   ("GET", "/api/admin/exports/steps.csv"), ("GET", "/api/admin/exports/participants.csv"),
                   ("POST", "/api/admin/logout"), ("GET", "/api/admin/metrics"), ("GET", "/api/admin/rounds"),
                   ("GET", "/api/admin/agents")]


@pytest.fixture
def client(sqlite_url) -> Any:
    with TestClient(create_app(study_settings(sqlite_url))) as c:
        yield c


def test_passwords_are_kept_as_salted_scrypt_hashes():
    first, second = hash_password("secret"), hash_password("secret")
    assert first != second and first.startswith("scrypt$") and "secret" not in first
    assert verify_password("secret", first) and not verify_password("Secret", first)
    auth = AdminAuth(username="admin", password_hash=first, session_s=60, secure_cookies=False)
    assert "secret" not in repr(vars(auth)) and auth.check("admin", "secret") and not auth.check("root", "secret")
    with pytest.raises(ValueError, match="scrypt"):
        AdminAuth(username="admin", password_hash="plain-text", session_s=60, secure_cookies=False)


def test_admin_endpoints_refuse_without_credentials_or_with_wrong_ones(client):
    for method, path in ADMIN_ENDPOINTS:
        assert client.request(method, path, json={}).status_code == 401, path
        assert client.request(method, path, json={}, auth=("admin", "wrong")).status_code == 401, path
        assert client.request(method, path, json={}, auth=("root", "secret")).status_code == 401, path
        client.app.state.admin_auth.throttle.succeeded("testclient")  # else 429 from the 11th wrong try
    assert client.get("/api/admin/session", auth=ADMIN).json() == {"username": "admin"}


def test_a_login_gives_an_httponly_samesite_strict_session_and_logout_ends_it(client):
    assert client.post("/api/admin/login", json={"username": "admin", "password": "nope"}).status_code == 401
    response = client.post("/api/admin/login", json={"username": "admin", "password": "secret"})
    assert response.status_code == 204
    cookies = {c.split("=", 1)[0]: c for c in response.headers.get_list("set-cookie")}
    session = cookies["e3t_admin"].lower()
    assert "httponly" in session and "samesite=strict" in session and "path=/" in session
    assert "httponly" not in cookies["e3t_csrf"].lower()  # the page reads it for the double-submit header
    assert client.get("/api/admin/session").json() == {"username": "admin"}
    assert client.get("/api/admin/participants").status_code == 200
    csrf = client.cookies["e3t_csrf"]
    assert client.post("/api/admin/logout", headers={"X-CSRF-Token": csrf}).status_code == 204
    client.cookies.clear()
    assert client.get("/api/admin/session").status_code == 401


def test_state_changing_admin_requests_with_the_cookie_need_the_csrf_token_or_the_own_origin(client):
    client.post("/api/admin/login", json={"username": "admin", "password": "secret"})
    csrf = client.cookies["e3t_csrf"]
    bare = client.post("/api/admin/participants", json={"count": 1})
    assert bare.status_code == 403 and "X-CSRF-Token" in bare.json()["detail"]
    wrong = client.post("/api/admin/participants", json={"count": 1}, headers={"X-CSRF-Token": "forged"})
    assert wrong.status_code == 403
    foreign = client.post("/api/admin/participants", json={"count": 1},
                          headers={"X-CSRF-Token": csrf, "Origin": "https://evil.example"})
    assert foreign.status_code == 403 and "cross-site" in foreign.json()["detail"]
    assert client.post("/api/admin/participants", json={"count": 1}, headers={"X-CSRF-Token": csrf}).status_code == 201
    same_site = client.post("/api/admin/participants", json={"count": 1}, headers={"Origin": "http://testserver"})
    assert same_site.status_code == 201  # what the admin page's fetch sends
    assert client.post("/api/admin/login", json={"username": "admin", "password": "secret"},
                       headers={"Origin": "https://evil.example"}).status_code == 403


def test_games_can_no_longer_be_created_without_the_admin(client):
    body = {"layout": "cramped_room", "agent": "random"}
    refused = client.post("/api/games", json=body)
    assert refused.status_code == 401
    assert client.post("/api/games", json=body, auth=ADMIN).status_code == 201


def test_enrolment_checks_its_body_and_hands_out_distinct_links(client):
    assert client.post("/api/admin/participants", json={"count": 2, "external_id": "x"}, auth=ADMIN).status_code == 422
    assert client.post("/api/admin/participants", json={"count": 0}, auth=ADMIN).status_code == 422
    one = client.post("/api/admin/participants", json={"external_id": "PROLIFIC-1"}, auth=ADMIN).json()
    many = client.post("/api/admin/participants", json={"count": 3}, auth=ADMIN).json()
    made = one["participants"] + many["participants"]
    assert [p["index"] for p in made] == [0, 1, 2, 3] and made[0]["external_id"] == "PROLIFIC-1"
    assert len({p["token"] for p in made}) == 4 and all(p["link"] == f"/p/{p['token']}" for p in made)
    progress = client.get("/api/admin/participants", auth=ADMIN).json()
    assert progress["totals"]["enrolled"] == 4 and progress["study"]["rounds_total"] == 2
    assert [p["stage"] for p in progress["participants"]] == ["enrolled"] * 4


def test_enrolment_is_refused_with_a_clear_error_when_an_agent_for_a_layout_is_missing(sqlite_url):
    with TestClient(create_app(study_settings(sqlite_url, protocol=PAPER_PROTOCOL, agent_map={}))) as c:
        response = c.post("/api/admin/participants", json={"count": 1}, auth=ADMIN)
    assert response.status_code == 503
    assert "no agent for 'e3t' on 'cramped_room'" in response.json()["detail"]


class _Trained(FakePolicy):
    def __init__(self, name: str, algorithm: str, layout: str) -> None:
        super().__init__(name, layout=layout)
        self.info = PolicyInfo(name=name, algorithm=algorithm, layout=layout)


def test_logical_agents_resolve_to_the_checkpoint_of_their_algorithm_and_layout():
    protocol = load_protocol(PAPER_PROTOCOL)
    registry = AgentRegistry()
    for layout in protocol.layouts:
        registry.add(_Trained(f"e3t_{layout}_s1", "e3t", layout))
        registry.add(_Trained(f"e3t_{layout}_s0", "e3t", layout))
        registry.add(_Trained(f"mep_{layout}_s0", "mep", layout))
    table = resolve_agents(protocol, registry, agent_map={})
    table.check_complete()
    assert table.get("e3t", "counter_circuit") == "e3t_counter_circuit_s0"  # the first by name
    assert table.get("mep", "cramped_room") == "mep_cramped_room_s0"
    assert table.get("stay", "tutorial") == "stay"
    partial = AgentRegistry()
    partial.add(_Trained("e3t_cramped_room_s0", "e3t", "cramped_room"))
    missing = resolve_agents(protocol, partial, agent_map={"mep": "stay"})
    assert missing.get("mep", "counter_circuit") == "stay"
    with pytest.raises(MissingAgent, match="no agent for 'e3t' on 'counter_circuit'"):
        missing.check_complete()


@pytest.fixture(scope="module")
def played(tmp_path_factory) -> Any:
    url = f"sqlite:///{tmp_path_factory.mktemp('exports') / 'study.db'}"
    with live_server(study_settings(url)) as base:
        enrol(base, external_id="PROLIFIC-7")  # enrolled, never started: in participants and assignments only
        results = bots(base, 2)
        assert [r.stage for r in results] == ["done", "done"]
        yield base, [r.token for r in results]


def _download(base: str, name: str) -> httpx.Response:
    response = httpx.get(f"{base}/api/admin/exports/{name}.csv", auth=ADMIN, timeout=60)
    assert response.status_code == 200, response.text
    return response


def test_exports_are_byte_stable_and_parse_back_into_the_schema_columns(played, tmp_path):
    base, tokens = played
    listing = httpx.get(f"{base}/api/admin/exports", auth=ADMIN).json()["exports"]
    assert [e["name"] for e in listing] == list(S.TABLES)
    for table in S.TABLES.values():
        first, second = _download(base, table.name), _download(base, table.name)
        assert first.content == second.content, table.name
        assert first.headers["content-type"] == "text/csv; charset=utf-8"
        assert first.headers["content-disposition"] == f'attachment; filename="{table.filename}"'
        (tmp_path / table.filename).write_bytes(first.content)
        frame = table.read(tmp_path)
        assert list(frame.columns) == list(table.names)
        text = first.text
        assert not any(token in text for token in tokens), f"{table.name} leaks a participant link"
    participants = S.PARTICIPANTS.read(tmp_path)
    assert len(participants) == 3 and sorted(participants["stage"]) == ["done", "done", "enrolled"]
    assert "PROLIFIC-7" in set(participants["external_id"])
    rounds = S.ROUNDS.read(tmp_path)
    assert len(rounds) == 4 and set(rounds["agent"]) == {"stay", "random"}
    assert set(rounds["agent_label"]) == {"Agent A", "Agent B"}
    assert len(S.ASSIGNMENTS.read(tmp_path)) == 6
    assert len(S.STEPS.read(tmp_path)) == 4 * 20 == len(S.HUMAN_AI_TRIALS.read(tmp_path))
    answers = S.QUESTIONNAIRES.read(tmp_path)
    assert set(answers["kind"]) >= {"likert", "preference"} and set(answers["agent"]) >= {"stay", "random"}
    assert pd.read_csv(io.StringIO(_download(base, "steps").text)).shape[1] == len(S.STEPS.names)


def test_an_unknown_export_is_not_found(played):
    base, _ = played
    assert httpx.get(f"{base}/api/admin/exports/secrets.csv", auth=ADMIN).status_code == 404
    assert httpx.get(f"{base}/api/admin/exports/steps.json", auth=ADMIN).status_code == 404


def test_participants_of_another_protocol_in_the_database_are_counted_not_fatal_to_progress_or_exports(
        sqlite_url, tmp_path):
    """A pilot under an earlier version of the protocol file shares the database: the page and the exports
    cover this protocol's participants and say how many others there are, instead of failing."""
    with live_server(study_settings(sqlite_url)) as base:
        enrol(base, count=2)
    edited = tmp_path / "short_protocol.toml"
    edited.write_text(SHORT_PROTOCOL.read_text() + "\n# edited after the pilot\n")
    with live_server(study_settings(sqlite_url, protocol=edited)) as base:
        bots(base, 1)
        progress = httpx.get(f"{base}/api/admin/participants", auth=ADMIN, timeout=30)
        assert progress.status_code == 200, progress.text
        body = progress.json()
        assert body["totals"]["enrolled"] == 1 and [p["stage"] for p in body["participants"]] == ["done"]
        [(other, count)] = body["other_protocols"].items()
        assert count == 2 and other.startswith(body["study"]["name"] + " (sha256 ")
        out = tmp_path / "exports"
        out.mkdir()
        for name in S.TABLES:
            (out / f"{name}.csv").write_bytes(_download(base, name).content)
    assert len(S.PARTICIPANTS.read(out)) == 1
    assert len(S.ROUNDS.read(out)) == 2 and len(S.STEPS.read(out)) == len(S.HUMAN_AI_TRIALS.read(out)) == 2 * 20


def _postgres_study(postgres_url):
    """A migrated database on PostgreSQL and a function that starts a round in it from another session,
    as a game starting elsewhere while an export runs."""
    from server import migrate
    from server.db import Database
    from server.models import Round

    db = Database(url=postgres_url)
    migrate.upgrade(db.engine)

    def add_round() -> None:
        db.write_sync(lambda s: s.add(Round(layout="cramped_room", agent_name="stay", agent_algorithm="scripted",
                                            human_seat=0, seed=0, tick_ms=150.0, round_steps=3, rules="paper")))

    return db, add_round


@pytest.mark.postgres
def test_an_export_on_postgres_reads_one_snapshot_while_the_study_goes_on(postgres_url, monkeypatch):
    from sqlalchemy import func, select

    from server import exports
    from server.models import Round

    db, add_round = _postgres_study(postgres_url)

    def count_twice(name, session, protocol):
        yield str(session.scalar(select(func.count()).select_from(Round)))
        add_round()
        yield str(session.scalar(select(func.count()).select_from(Round)))

    monkeypatch.setattr(exports, "_chunks", count_twice)
    add_round()
    try:
        assert list(exports.export_chunks("rounds", db.sessions, load_protocol(SHORT_PROTOCOL))) == ["1", "1"]
    finally:
        db.close()


@pytest.mark.postgres
def test_the_export_command_reads_every_table_from_one_snapshot_on_postgres(postgres_url, monkeypatch, tmp_path):
    from sqlalchemy import func, select

    from server import exports
    from server.models import Round

    db, add_round = _postgres_study(postgres_url)

    def count_then_add(name, session, protocol):
        yield str(session.scalar(select(func.count()).select_from(Round)))
        add_round()

    monkeypatch.setattr(exports, "_chunks", count_then_add)
    add_round()
    try:
        paths = exports.write_exports(tmp_path, db.sessions, load_protocol(SHORT_PROTOCOL))
        assert [p.read_text() for p in paths] == ["1"] * len(exports.EXPORT_ORDER)
        with db.sessions() as session:
            assert session.scalar(select(func.count()).select_from(Round)) == 1 + len(exports.EXPORT_ORDER)
    finally:
        db.close()
