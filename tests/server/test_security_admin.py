"""Admin sessions from an attacker's side (test_admin_study.py covers the hash, cookie flags and
CSRF): forged, replayed-after-logout and participant-token cookies are refused, a refusal never
asks the browser for Basic credentials, and a foreign Origin is refused even with the password."""

from __future__ import annotations

import json
from typing import Any

import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from tests.server.study_utils import ADMIN, study_settings


@pytest.fixture
def client(sqlite_url) -> Any:
    with TestClient(create_app(study_settings(sqlite_url))) as c:
        yield c


def _login(client: TestClient) -> tuple[str, str]:
    assert client.post("/api/admin/login", json={"username": ADMIN[0], "password": ADMIN[1]}).status_code == 204
    return client.cookies["e3t_admin"], client.cookies["e3t_csrf"]


def test_a_forged_or_participant_token_session_cookie_is_refused(client):
    token = client.post("/api/admin/participants", json={"count": 1}, auth=ADMIN).json()["participants"][0]["token"]
    for forged in ["x", "admin", "0" * 43, token, ADMIN[1]]:
        client.cookies.clear()
        client.cookies.set("e3t_admin", forged)
        response = client.get("/api/admin/session")
        assert response.status_code == 401, forged
        assert "www-authenticate" not in response.headers  # no browser Basic prompt to phish or cache


def test_a_session_cookie_replayed_after_logout_is_refused(client):
    session, csrf = _login(client)
    assert client.post("/api/admin/logout", headers={"X-CSRF-Token": csrf}).status_code == 204
    client.cookies.clear()
    client.cookies.set("e3t_admin", session)
    client.cookies.set("e3t_csrf", csrf)
    assert client.get("/api/admin/session").status_code == 401
    assert client.post("/api/admin/participants", json={"count": 1}, headers={"X-CSRF-Token": csrf}).status_code == 401


def test_a_foreign_origin_is_refused_even_with_the_password(client):
    response = client.post("/api/admin/participants", json={"count": 1}, auth=ADMIN,
                           headers={"Origin": "https://evil.example"})
    assert response.status_code == 403


def test_sessions_are_distinct_and_unguessable(client):
    first, first_csrf = _login(client)
    client.cookies.clear()
    second, second_csrf = _login(client)
    assert len({first, second, first_csrf, second_csrf}) == 4
    assert min(len(first), len(second)) >= 43  # 32 random bytes, URL-safe


def test_a_participants_game_cannot_be_taken_by_guessing_its_id(client):
    token = client.post("/api/admin/participants", json={"count": 1}, auth=ADMIN).json()["participants"][0]["token"]
    assert client.post(f"/api/participant/{token}/consent", json={"agree": True}).status_code == 200
    ticket = client.post(f"/api/participant/{token}/tutorial/start", json={}).json()
    game_id = ticket["game_id"]
    assert ticket["ws_path"].startswith(f"/ws/games/{game_id}?ticket=")
    for guess in (f"/ws/games/{game_id}", f"/ws/games/{game_id}?ticket=wrong"):  # the bare id, a made-up ticket
        with client.websocket_connect(guess) as intruder:
            first = json.loads(intruder.receive_text())
        assert first["type"] == "error" and first["code"] == "not_running"
    with client.websocket_connect(ticket["ws_path"]) as participant:  # the game is still there for its owner
        assert json.loads(participant.receive_text())["type"] == "game_start"


def test_wrong_logins_from_one_address_are_throttled_before_the_password_is_checked(client, monkeypatch):
    import server.auth as auth

    for _ in range(auth.LOGIN_FAILURES_LIMIT):
        assert client.post("/api/admin/login", json={"username": "admin", "password": "guess"}).status_code == 401
    checked: list[str] = []
    real = auth.verify_password
    monkeypatch.setattr(auth, "verify_password",
                        lambda password, stored: checked.append(password) or real(password, stored))
    for attempt in ({"username": ADMIN[0], "password": "guess"}, {"username": ADMIN[0], "password": ADMIN[1]}):
        refused = client.post("/api/admin/login", json=attempt)
        assert refused.status_code == 429 and "too many wrong logins" in refused.json()["detail"]
        assert 0 < int(refused.headers["retry-after"]) <= auth.LOGIN_WINDOW_S
    basic = client.get("/api/admin/session", auth=("admin", "guess"))  # HTTP Basic counts the same way
    assert basic.status_code == 429
    assert checked == []  # a throttled address costs no scrypt


def test_the_throttle_lets_an_address_try_again_once_its_oldest_failure_leaves_the_window():
    from server.auth import LoginThrottle

    now = [1000.0]
    throttle = LoginThrottle(limit=3, window_s=60.0, clock=lambda: now[0])
    for step in range(3):
        assert throttle.retry_after("10.0.0.1") == 0.0
        throttle.failed("10.0.0.1")
        now[0] += 10.0 * (step < 2)  # failures at 1000, 1010, 1020
    assert throttle.retry_after("10.0.0.1") == pytest.approx(40.0)  # the one at 1000 leaves at 1060
    assert throttle.retry_after("10.0.0.2") == 0.0  # another address is not affected
    now[0] = 1060.5
    assert throttle.retry_after("10.0.0.1") == 0.0
    throttle.failed("10.0.0.1")
    throttle.succeeded("10.0.0.1")  # the researcher got it right: the count starts again
    assert throttle.retry_after("10.0.0.1") == 0.0 and throttle._recent("10.0.0.1") == []


def test_reading_a_participants_live_game_does_not_hand_out_its_ticket(client):
    token = client.post("/api/admin/participants", json={"count": 1}, auth=ADMIN).json()["participants"][0]["token"]
    assert client.post(f"/api/participant/{token}/consent", json={"agree": True}).status_code == 200
    ticket = client.post(f"/api/participant/{token}/tutorial/start", json={}).json()
    read = client.get(f"/api/games/{ticket['game_id']}")  # anyone may read a game's status, without a login
    assert read.status_code == 200 and read.json()["status"] == "created"
    assert "ticket" not in read.json()["ws_path"]
    with client.websocket_connect(read.json()["ws_path"]) as intruder:
        assert json.loads(intruder.receive_text())["code"] == "not_running"
