"""The participant's pages end to end: consent -> practice -> rounds -> questionnaire -> thank-you,
then the admin's login and a CSV download, driven with the keyboard like a participant would.

Two versions share one driver: against the stand-in of docs/participant_api.md (tests/browser/
fake_api.py, real games on a real server), which runs today, and against the server's own
participant endpoints (issue 7), skipped until the server has them.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import httpx
import pytest

from server.app import create_app
from server.config import Settings
from tests.browser.conftest import screenshot
from tests.browser.fake_api import FakeStudy
from tests.server.utils import Recorded, live_server, settings_for

pytestmark = pytest.mark.browser

SHORT_PROTOCOL = Path(__file__).with_name("short_protocol.toml")
ROUND_STEPS = 30
TICK_MS = 50.0


def _view(page: Any) -> str:
    return page.evaluate("document.body.dataset.view || ''")


def _wait_view_change(page: Any, old: str, timeout_s: float = 20.0) -> str:
    page.wait_for_function(f"(document.body.dataset.view || '') !== {old!r}", timeout=timeout_s * 1000)
    return _view(page)


def _consent(page: Any) -> None:
    go = page.get_by_role("button", name="I agree – continue")
    go.click()  # without the box ticked: refused on the page
    assert page.get_by_text("Please tick the box to take part.").is_visible()
    assert page.get_by_role("checkbox").get_attribute("aria-invalid") == "true"
    page.get_by_role("checkbox").focus()
    page.keyboard.press("Space")
    go.focus()
    page.keyboard.press("Enter")


def _play(page: Any, presses: list[str]) -> None:
    page.wait_for_function("window.__e3tStudy.game && window.__e3tStudy.game.phase === 'running'", timeout=15_000)
    for key in presses:
        page.keyboard.press(key)
        time.sleep(TICK_MS / 1000 * 1.5)


def _answer_questionnaire(page: Any) -> None:
    submit = page.get_by_role("button", name="Submit answers")
    submit.click()  # nothing answered yet: every question is flagged, nothing is sent
    summary = page.locator(".error-summary")
    assert summary.is_visible()
    assert "5 questions still need an answer" in summary.inner_text()
    assert page.locator("fieldset[aria-invalid=true]").count() == 5
    screenshot(page, "questionnaire-errors")
    # Keyboard only: focus a group's first option, Space chooses it, arrows move the choice.
    groups = page.locator("fieldset.likert-question")
    for i in range(groups.count()):
        groups.nth(i).locator("input").first.focus()
        page.keyboard.press("Space")
        for _ in range(3):
            page.keyboard.press("ArrowRight")  # -> 4
    page.locator("fieldset.preference-question input").first.focus()
    page.keyboard.press("Space")
    assert page.locator("fieldset[aria-invalid=true]").count() == 0  # each error went with its answer
    screenshot(page, "questionnaire")
    submit.focus()
    page.keyboard.press("Enter")


def drive_participant(page: Any, url: str, *, screenshots: bool = True, max_steps: int = 40) -> dict[str, Any]:
    """Take one participant from their link to the thank-you page; returns what happened."""
    seen: list[str] = []
    page.goto(url)
    page.wait_for_function("document.body.dataset.view", timeout=15_000)
    for _ in range(max_steps):
        view = _view(page)
        seen.append(view)
        shots = {"enrolled": "consent", "consented": "instructions", "between_rounds": "pause", "done": "thank-you"}
        if screenshots and view in shots:
            screenshot(page, shots[view])
        if view == "enrolled":
            _consent(page)
        elif view in ("consented", "tutorial"):
            assert page.evaluate("document.activeElement.textContent").startswith(("Start", "Restart"))
            page.keyboard.press("Enter")  # the start button has the focus
        elif view == "between_rounds":
            assert page.evaluate("document.activeElement.textContent").startswith("Start round")
            page.keyboard.press("Enter")
        elif view == "game":
            _play(page, ["ArrowRight", "ArrowUp", "Space"])
            if screenshots:
                screenshot(page, "round")
        elif view == "questionnaire":
            _answer_questionnaire(page)
        elif view == "done":
            code = page.locator("#completion-code").inner_text()
            return {"views": seen, "completion_code": code}
        elif view == "error":
            raise AssertionError(f"the page shows an error: {page.locator('main').inner_text()}")
        _wait_view_change(page, view)
    raise AssertionError(f"did not reach the thank-you page; views: {seen}")


def _admin_download(page: Any, base: str, *, user: str, password: str, tmp_path: Path,
                    through_downloads: bool = True) -> dict[str, str]:
    """Log in (a wrong password first), then fetch every export the page offers a button for.

    ``through_downloads=False`` reads each button's link with fetch() instead of clicking it:
    Chromium cancels downloads whose response Playwright's interception supplied (the fake API).
    """
    page.goto(f"{base}/admin")
    page.get_by_label("User name").fill(user)
    page.get_by_label("Password").fill("wrong")
    page.get_by_role("button", name="Log in").click()
    page.get_by_text("Wrong user name or password.").wait_for()
    page.get_by_label("Password").fill(password)
    page.get_by_label("Password").press("Enter")
    page.get_by_role("heading", name="Participants and progress").wait_for()
    page.locator("table tbody tr").first.wait_for()
    screenshot(page, "admin")
    buttons = page.locator("a[data-export]")
    names = [buttons.nth(i).get_attribute("data-export") for i in range(buttons.count())]
    files = {}
    for name in names:
        link = page.locator(f"a[data-export={name}]")
        assert link.get_attribute("download") == f"{name}.csv"
        if not through_downloads:
            files[name] = page.evaluate("(href) => fetch(href).then((r) => r.text())", link.get_attribute("href"))
            continue
        with page.expect_download() as info:
            page.locator(f"a[data-export={name}]").click()
        path = tmp_path / info.value.suggested_filename
        info.value.save_as(str(path))
        files[name] = path.read_text()
    return files


def _game_presses(database_url: str, game_id: int, *, seat: int) -> list[int]:
    return [getattr(s, f"action_{seat}") for s in Recorded(database_url, game_id).steps if s.human_seq is not None]


def test_a_participant_goes_from_consent_to_thank_you_on_the_documented_api(page, sqlite_url, tmp_path):
    settings = settings_for(sqlite_url, tick_ms=TICK_MS, round_steps=ROUND_STEPS)
    with live_server(settings) as base:
        fake = FakeStudy(server=base)  # the short protocol: 30-step rounds at 50 ms
        page.route("**/api/participant/**", fake.handle)
        page.route("**/api/admin/**", fake.handle)
        result = drive_participant(page, f"{base}/p/{fake.token}")
        files = _admin_download(page, base, user="admin", password="secret", tmp_path=tmp_path,
                                through_downloads=False)

    assert result["completion_code"] == "E3T-7KQ2-M9XD"
    views = result["views"]
    assert views[0] == "enrolled" and views[-1] == "done"
    assert views.count("game") == 3  # the practice and two rounds
    assert len(fake.games) == 3 and len(fake.scores) == 2
    # The documented answer shape, accepted by study.flow (validate_answers) in the fake.
    first_played = fake.rated_labels()[0]
    assert fake.submitted == [{"layout": "cramped_room", "answers": {
        "intelligence": {"Agent A": 4, "Agent B": 4}, "coordination": {"Agent A": 4, "Agent B": 4},
        "preference": first_played, "comments": None}}]
    assert fake.position.stage.value == "done" and fake.position.rounds_completed == 2
    # The keys pressed in every game reached the server and were recorded in the human's seat.
    assert [g["seat"] for g in fake.games] == [0, 1, 1]  # the practice, then participant 0's seat
    for game in fake.games:
        presses = _game_presses(sqlite_url, game["id"], seat=game["seat"])
        assert presses[:3] == [2, 0, 5], (game, presses)
    assert set(files) == {"participants", "assignments", "rounds", "steps", "questionnaires", "human_ai_trials"}
    assert files["steps"].startswith("participant_index,")
    assert page.js_errors == []


def _server_has_participant_api() -> bool:
    app = create_app(Settings(database_url="sqlite://"))
    return "/api/participant/{token}/state" in app.openapi()["paths"]  # routers are nested: ask the schema


@pytest.mark.skipif(not _server_has_participant_api(),
                    reason="the server has no participant endpoints yet (issue 7: docs/participant_api.md)")
def test_a_participant_goes_from_consent_to_thank_you_and_the_admin_downloads_the_csvs(page, sqlite_url, tmp_path):
    extra = {"protocol": SHORT_PROTOCOL} if "protocol" in Settings.model_fields else {}
    settings = settings_for(sqlite_url, tick_ms=TICK_MS, round_steps=ROUND_STEPS, **extra)
    with live_server(settings) as base:
        enrolled = httpx.post(f"{base}/api/admin/participants", json={"external_id": "e2e-1"},
                              auth=("admin", "secret"), timeout=10)
        assert enrolled.status_code == 201, enrolled.text
        link = enrolled.json()["participants"][0]["link"]
        result = drive_participant(page, f"{base}{link}")
        files = _admin_download(page, base, user="admin", password="secret", tmp_path=tmp_path)
    assert result["completion_code"]
    assert "e2e-1" in files["participants"]
    assert files["steps"].count("\n") > ROUND_STEPS  # every played tick is exported
    assert page.js_errors == []


def test_the_admin_page_says_how_many_participants_of_another_protocol_it_leaves_out(page, sqlite_url, tmp_path):
    edited = tmp_path / "short_protocol.toml"
    edited.write_text(SHORT_PROTOCOL.read_text() + "\n# edited after the pilot\n")
    for protocol, count in ((SHORT_PROTOCOL, 2), (edited, 1)):  # a pilot, then the study, in one database
        with live_server(settings_for(sqlite_url, protocol=protocol)) as base:
            enrolled = httpx.post(f"{base}/api/admin/participants", json={"count": count},
                                  auth=("admin", "secret"), timeout=10)
            assert enrolled.status_code == 201, enrolled.text
    with live_server(settings_for(sqlite_url, protocol=edited)) as base:
        page.goto(f"{base}/admin")
        page.get_by_label("User name").fill("admin")
        page.get_by_label("Password").fill("secret")
        page.get_by_label("Password").press("Enter")
        page.locator("table tbody tr").first.wait_for()
        assert page.locator("table tbody tr").count() == 1
        note = page.locator("[data-other-protocols]")
        assert "2 under " in note.inner_text() and "another protocol" in note.inner_text()
    assert page.js_errors == []
