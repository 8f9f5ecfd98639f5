"""The server process is SIGKILLed mid-round: what was flushed stays, and a restart marks the round."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from server.bench import wait_healthy
from tests.server.utils import Recorded, free_port, run

TICK_MS = 20.0
FLUSH_S = 0.25


def _start(tmp: Path, database_url: str, port: int, log_name: str) -> subprocess.Popen[bytes]:
    env = dict(os.environ, E3T_DATABASE_URL=database_url, E3T_PORT=str(port), E3T_HOST="127.0.0.1",
               E3T_TICK_MS=str(TICK_MS), E3T_FLUSH_INTERVAL_S=str(FLUSH_S), E3T_LOG_LEVEL="warning",
               E3T_CHECKPOINT_DIR=str(tmp / "no-checkpoints"), E3T_ADMIN_PASSWORD="kill-test-secret",
               E3T_OPEN_GAMES="true")
    log = (tmp / log_name).open("wb")
    return subprocess.Popen([sys.executable, "-m", "server.cli", "serve"], env=env, stdout=log,
                            stderr=subprocess.STDOUT, cwd=Path(__file__).resolve().parents[2])


async def _play_until_killed(ws_url: str, process: subprocess.Popen[bytes], *, kill_after: int) -> int:
    """Play, SIGKILL the server after ``kill_after`` states; returns the last timestep seen."""
    last = 0
    async with connect(ws_url) as ws:
        await ws.recv()
        await ws.send(json.dumps({"type": "ready", "version": 1}))
        seq = 0
        try:
            async for raw in ws:
                message = json.loads(raw)
                if message["type"] != "state":
                    continue
                last = message["timestep"]
                await ws.send(json.dumps({"type": "action", "version": 1, "seq": seq, "action": seq % 6,
                                          "client_time": 0.0}))
                seq += 1
                if last == kill_after:
                    process.send_signal(signal.SIGKILL)
        except ConnectionClosed:
            pass
    return last


@pytest.mark.timing
def test_a_sigkilled_server_keeps_every_flushed_step_and_marks_the_round_interrupted_on_restart(tmp_path):
    database_url = f"sqlite:///{tmp_path / 'study.db'}"
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    server = _start(tmp_path, database_url, port, "first.log")
    try:
        wait_healthy(base, process=server)
        response = httpx.post(f"{base}/api/games", json={"layout": "cramped_room", "agent": "random"}, timeout=10)
        assert response.status_code == 201, response.text
        game = response.json()
        last_seen = run(_play_until_killed(f"ws://127.0.0.1:{port}{game['ws_path']}", server, kill_after=150))
        assert server.wait(timeout=10) == -signal.SIGKILL
    finally:
        if server.poll() is None:
            server.kill()
            server.wait()

    before = Recorded(database_url, game["id"])
    assert before.round.status == "running"  # nobody marked it: the process died
    steps = [s.timestep for s in before.steps]
    k = len(steps)
    assert steps == list(range(k))  # a gapless prefix: batches commit whole and in order
    # At most one flush interval (plus the kill's own latency) of played steps is lost, never more.
    one_second = int(1000 / TICK_MS)
    assert last_seen - one_second <= k <= last_seen + 5, (k, last_seen)

    restarted = _start(tmp_path, database_url, port, "second.log")
    try:
        wait_healthy(base, process=restarted)
        after = httpx.get(f"{base}/api/games/{game['id']}", timeout=5).json()
    finally:
        restarted.send_signal(signal.SIGINT)
        restarted.wait(timeout=30)
    assert after["status"] == "interrupted"
    assert after["steps_played"] == k
    recorded = Recorded(database_url, game["id"])
    assert recorded.round.status == "interrupted"
    assert recorded.round.end_detail == "the server process that ran it stopped"
    assert [s.timestep for s in recorded.steps] == list(range(k))
    assert recorded.round.final_score == (recorded.steps[-1].score if recorded.steps else 0.0)
