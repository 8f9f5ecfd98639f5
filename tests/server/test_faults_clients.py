"""Clients that misbehave: one that stops reading cannot stall games or grow the server; one that
floods is throttled (one error, counts not rows) and, past the limit, closed with code 4429."""

from __future__ import annotations

import asyncio
import base64
import contextlib
import json
import os
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import httpx
import pytest
import uvicorn
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from server.app import create_app
from server.config import Settings
from server.routes.games import CLOSE_FLOOD
from tests.server.utils import Recorded, create_game, live_server, run, settings_for, wait_for_status

READY = json.dumps({"type": "ready", "version": 1})
STEPS = 600


async def _play_normally(ws_url: str) -> list[float]:
    """A reading client; returns the gaps between its states (ms)."""
    gaps: list[float] = []
    last: float | None = None
    async with connect(ws_url) as ws:
        await ws.recv()
        await ws.send(READY)
        async for raw in ws:
            message = json.loads(raw)
            if message["type"] == "state":
                now = time.perf_counter()
                if last is not None:
                    gaps.append((now - last) * 1000.0)
                last = now
            elif message["type"] == "round_end":
                assert message["reason"] == "completed"
                return gaps
    raise AssertionError("no round_end")


@contextmanager
def _server_with_small_socket_buffers(settings: Settings) -> Iterator[str]:
    """A uvicorn server whose connections have 4 KB send buffers (accepted sockets inherit the
    listener's): without that, Linux grows a loopback send buffer to megabytes and a test would
    need thousands of states before a client that stops reading holds anything up."""
    listener = socket.socket()
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
    listener.bind(("127.0.0.1", 0))
    port = listener.getsockname()[1]
    config = uvicorn.Config(create_app(settings, loader=None), log_level="warning", lifespan="on", loop="asyncio")
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, kwargs={"sockets": [listener]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        assert thread.is_alive() and time.monotonic() < deadline, "the test server did not start"
        time.sleep(0.02)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=30)
        listener.close()


@pytest.mark.timing
def test_a_client_that_stops_reading_stalls_no_game_and_its_outbox_stays_bounded(sqlite_url):
    settings = settings_for(sqlite_url, tick_ms=5.0, round_steps=STEPS, outbox_size=16)
    with _server_with_small_socket_buffers(settings) as base:
        slow_game, fast_game = create_game(base), create_game(base)
        ws = base.replace("http", "ws")

        async def scenario() -> tuple[list[float], bytes, str]:
            slow = await asyncio.to_thread(_raw_client_that_sends_ready, int(base.rsplit(":", 1)[1]),
                                           slow_game["ws_path"])
            try:
                gaps = await _play_normally(ws + fast_game["ws_path"])
                # The slow client's own game played on without it reading a thing.
                status = (await asyncio.to_thread(wait_for_status, base, slow_game["id"]))["status"]
                slow.setblocking(False)
                received = b""
                with contextlib.suppress(BlockingIOError):  # now read: what is left is bounded
                    while chunk := slow.recv(1 << 20):
                        received += chunk
                        await asyncio.sleep(0.05)
            finally:
                slow.close()
            return gaps, received, status

        gaps, received, slow_status = run(scenario())
        metrics = httpx.get(f"{base}/api/admin/metrics", auth=("admin", "secret"), timeout=5).json()
    assert slow_status == "completed"
    assert len(gaps) == STEPS - 1  # the other game's client got every state ...
    fast = sorted(s.lateness_ms for s in Recorded(sqlite_url, fast_game["id"]).steps)
    # ... and the game kept its clock: a stall behind the slow socket would last the rest of the 3 s round,
    # so the bounds leave room for a loaded machine's odd late tick and still catch one.
    assert len(fast) == STEPS and fast[int(0.95 * STEPS)] < 20.0 and fast[-1] < 1000.0
    assert len(received) < STEPS * 800 / 2  # far from every state's bytes reached the client
    assert b'"round_end"' in received  # never dropped
    assert f'"timestep":{STEPS},'.encode() in received  # the newest state kept
    assert metrics["messages_dropped"] > 0
    recorded = Recorded(sqlite_url, slow_game["id"])
    assert [s.timestep for s in recorded.steps] == list(range(STEPS))  # the database has every step
    dropped = recorded.events_of("messages_dropped")
    assert len(dropped) == 1 and dropped[0].detail["count"] == metrics["messages_dropped"]


def _raw_client_that_sends_ready(port: int, path: str) -> socket.socket:
    """A websocket client that does the handshake, sends 'ready', and never reads again (a plain
    socket with a small receive buffer, so nothing in a client library reads for it)."""
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall((f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                  f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
    response = b""
    while b"\r\n\r\n" not in response:
        response += sock.recv(1)  # byte by byte: leave the frames after the headers unread
    assert response.startswith(b"HTTP/1.1 101"), response
    payload, mask = READY.encode(), os.urandom(4)
    sock.sendall(bytes([0x81, 0x80 | len(payload)]) + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload)))
    return sock


async def _flood(ws_url: str, *, messages: int) -> tuple[list[dict], int | None]:
    """Send ``messages`` pings at once, then read until the round ends or the server closes."""
    received: list[dict] = []
    async with connect(ws_url, max_size=2**24) as ws:
        await ws.recv()
        await ws.send(READY)
        try:
            for nonce in range(messages):
                await ws.send(json.dumps({"type": "ping", "version": 1, "nonce": nonce}))
            async for raw in ws:
                received.append(json.loads(raw))
                if received[-1]["type"] == "round_end":
                    break
        except ConnectionClosed:
            pass
    return received, ws.close_code


def test_a_burst_over_the_rate_is_dropped_with_one_error_and_counted_and_the_game_goes_on(sqlite_url):
    settings = settings_for(sqlite_url, tick_ms=50.0, round_steps=30, ws_rate_per_s=20.0, ws_burst=40,
                            ws_flood_close_after=200)
    with live_server(settings) as base:
        game = create_game(base)
        received, close_code = run(_flood(base.replace("http", "ws") + game["ws_path"], messages=150))
    pongs = [m for m in received if m["type"] == "pong"]
    limited = [m for m in received if m["type"] == "error"]
    assert received[-1] == {**received[-1], "type": "round_end", "reason": "completed", "steps_played": 30}
    assert close_code == 1000
    assert [m["code"] for m in limited] == ["rate_limited"]  # one error for the whole spell
    assert 39 <= len(pongs) < 60  # the burst (40, 'ready' took one) and what trickled in meanwhile
    recorded = Recorded(sqlite_url, game["id"])
    throttled = recorded.events_of("messages_throttled")
    assert len(throttled) == 1 and throttled[0].detail["count"] == 150 - len(pongs)  # a count, not a row each
    assert not recorded.events_of("protocol_error")


def test_a_client_that_keeps_flooding_is_closed_with_4429_and_its_round_ends(sqlite_url):
    settings = settings_for(sqlite_url, tick_ms=50.0, round_steps=400, ws_rate_per_s=20.0, ws_burst=40,
                            ws_flood_close_after=200)
    with live_server(settings) as base:
        game = create_game(base)
        received, close_code = run(_flood(base.replace("http", "ws") + game["ws_path"], messages=2000))
        final = wait_for_status(base, game["id"])
    assert close_code == CLOSE_FLOOD
    # One error when the spell began (and perhaps the goodbye, if the client read it before the close).
    assert {m["code"] for m in received if m["type"] == "error"} == {"rate_limited"}
    assert len([m for m in received if m["type"] == "error"]) <= 2
    assert final["status"] == "disconnected" and final["steps_played"] < 400
    recorded = Recorded(sqlite_url, game["id"])
    assert "over the rate limit" in (recorded.round.end_detail or "")
    assert recorded.events_of("messages_throttled")[0].detail["count"] == 201
    assert len(recorded.events) < 10  # connected, disconnected, the count: not 2000 rows
