"""Games: create one over HTTP, play it over a websocket.

The websocket handler only validates frames and hands them to the game; a separate sender
task drains the connection's bounded outbox, so the game never waits on a socket.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import secrets
import time
from typing import Annotated

from fastapi import APIRouter, HTTPException, Path, WebSocket, status
from starlette.websockets import WebSocketDisconnect, WebSocketState

from agents.overcooked.layouts import available_layouts
from server.auth import GameCreatorDep
from server.deps import GamesDep, SessionDep
from server.game import GameSession, IllegalTransition
from server.models import Round, RoundStatus
from server.outbox import Outbox
from server.protocol import ErrorMessage, ProtocolError, parse_client_message
from server.schemas import GameCreate, GamePublic
from server.throttle import TokenBucket, Verdict

log = logging.getLogger(__name__)
router = APIRouter(tags=["games"])

CLOSE_NORMAL = 1000
CLOSE_SERVER_RESTART = 1012  # what uvicorn closes open sockets with when the server shuts down
CLOSE_NO_GAME = 4404  # application close codes (4000-4999): no such game
CLOSE_TAKEN = 4409  # the game already has (or had) its connection
CLOSE_FLOOD = 4429  # the client kept sending faster than the rate limit (server/throttle.py)
# Round ids are 32-bit on PostgreSQL: a larger one is a 422, not a database error.
GameId = Annotated[int, Path(ge=1, le=2**31 - 1)]


def _public(game: GameSession, *, ws_path: str | None = None) -> GamePublic:
    return GamePublic(id=game.round_id, ws_path=game.ws_path if ws_path is None else ws_path, layout=game.layout.name,
                      human_seat=game.human_seat, tick_ms=game.tick_s * 1000.0, round_steps=game.round_steps,
                      status=game.status.value, steps_played=game.timestep, score=game.score)


@router.post("/api/games", status_code=status.HTTP_201_CREATED)
async def create_game(body: GameCreate, games: GamesDep, _: GameCreatorDep) -> GamePublic:
    if body.layout not in available_layouts():  # names only: never a path from a request
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT,
                            f"unknown layout {body.layout!r}; known: {', '.join(available_layouts())}")
    try:
        game = await games.create(layout=body.layout, agent=body.agent, human_seat=body.human_seat,
                                  seed=body.seed, rules=body.rules, tick_ms=body.tick_ms,
                                  round_steps=body.round_steps, participant_id=body.participant_id,
                                  agent_label=body.agent_label, colours=body.colours, meta=body.meta)
    except KeyError as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, str(exc.args[0])) from None
    except ValueError as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, str(exc)) from None
    return _public(game)


@router.get("/api/games/{game_id}")
def read_game(game_id: GameId, games: GamesDep, session: SessionDep) -> GamePublic:
    live = games.get(game_id)
    if live is not None:  # anyone may read this: the ticket goes only to whoever created the game
        return _public(live, ws_path=f"/ws/games/{game_id}")
    row = session.get(Round, game_id)
    if row is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no game {game_id}")
    # Not live: nothing to connect to, so no ticket to hand out.
    return GamePublic(id=row.id, ws_path=f"/ws/games/{row.id}", layout=row.layout, human_seat=row.human_seat,
                      tick_ms=row.tick_ms, round_steps=row.round_steps, status=row.status,
                      steps_played=row.steps_played, score=row.final_score)


@router.websocket("/ws/games/{game_id}")
async def play_game(websocket: WebSocket, game_id: int, ticket: str = "") -> None:
    games = websocket.app.state.games
    settings = websocket.app.state.settings
    max_bytes = settings.max_message_bytes
    await websocket.accept()
    game = games.get(game_id)
    # A wrong ticket reads exactly like a missing game: nothing tells a guesser that the id is live.
    if game is None or not secrets.compare_digest(ticket.encode(), game.ticket.encode()):
        await _refuse(websocket, "not_running", f"no live game {game_id} for this ticket", CLOSE_NO_GAME)
        return
    outbox = Outbox(capacity=settings.outbox_size)
    try:
        start = game.attach(outbox)
    except IllegalTransition as exc:
        await _refuse(websocket, "not_running", str(exc), CLOSE_TAKEN)
        return
    outbox.put(start)
    # Never below two messages a tick (a press a tick is what the input buffer takes, plus pings):
    # short test and demo ticks must not make a fair client a flooder.
    rate = max(settings.ws_rate_per_s, 2.0 / game.tick_s)
    bucket = TokenBucket(rate_per_s=rate, burst=settings.ws_burst, close_after=settings.ws_flood_close_after)
    sender = asyncio.create_task(_send_loop(websocket, outbox), name=f"sender-{game_id}")
    server_closing = False
    try:
        while True:
            frame = await websocket.receive()
            if frame["type"] == "websocket.disconnect":
                server_closing = frame.get("code") == CLOSE_SERVER_RESTART
                break
            verdict = bucket.take()  # before parsing: a flood must not cost a parse per frame
            if verdict is Verdict.CLOSE:
                await _close_flood(websocket, game, sender, bucket)
                break
            if verdict is not Verdict.ACCEPT:
                if verdict is Verdict.DROP_AND_TELL:
                    game.rate_limited(f"more than {rate:g} messages a second (burst "
                                      f"{settings.ws_burst}); excess messages are dropped unread, and the "
                                      f"connection is closed after {settings.ws_flood_close_after}")
                continue
            raw = frame.get("text")
            if raw is None:
                raw = frame.get("bytes") or b""
            received_at = time.time()
            try:
                message = parse_client_message(raw, max_bytes=max_bytes)
            except ProtocolError as exc:
                game.protocol_error(exc.code, exc.detail, raw_size=len(raw))
                continue
            game.handle(message, received_at=received_at)
    except (WebSocketDisconnect, RuntimeError):
        pass  # the socket is gone (or was closed by the sender after round_end)
    finally:
        game.detach(server_closing=server_closing)
        # asyncio.wait, not wait_for: a sender that was cancelled (flood) or failed must not skip the counts.
        _, pending = await asyncio.wait({sender}, timeout=15)
        for task in pending:
            task.cancel()
        game.connection_closed(dropped_messages=outbox.dropped, throttled_messages=bucket.dropped)


async def _close_flood(websocket: WebSocket, game: GameSession, sender: asyncio.Task[None],
                       bucket: TokenBucket) -> None:
    """End the round and close the socket with CLOSE_FLOOD; the client may not be reading, so the
    goodbye is bounded in time."""
    game.request_stop(RoundStatus.DISCONNECTED,
                      f"closed by the server: {bucket.dropped} messages over the rate limit")
    sender.cancel()
    await asyncio.gather(sender, return_exceptions=True)
    with contextlib.suppress(Exception):
        await asyncio.wait_for(_refuse(websocket, "rate_limited", "too many messages over the rate limit; closing",
                                       CLOSE_FLOOD), timeout=2)


async def _send_loop(websocket: WebSocket, outbox: Outbox) -> None:
    """Send queued messages until the game closes the outbox, then close the socket."""
    try:
        while (message := await outbox.get()) is not None:
            await websocket.send_text(message.model_dump_json())
        if websocket.application_state == WebSocketState.CONNECTED:
            await websocket.close(code=CLOSE_NORMAL)
    except Exception as exc:  # the client went away mid-send; the receive loop sees the disconnect
        log.debug("sender stopped: %s", exc)


async def _refuse(websocket: WebSocket, code: str, detail: str, close_code: int) -> None:
    await websocket.send_text(ErrorMessage(code=code, detail=detail).model_dump_json())
    await websocket.close(code=close_code)
