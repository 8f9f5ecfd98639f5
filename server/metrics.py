"""Timing figures the server keeps about itself: tick lateness, inference, database writes.

Bounded sample windows (a long-running server does not grow), summarised as percentiles by
``GET /api/admin/metrics`` and by ``e3t-study bench``.
"""

from __future__ import annotations

import gc
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

WINDOW = 500_000


def percentiles(samples: deque[float] | list[float]) -> dict[str, float | None]:
    """p50, p99 and max of ``samples`` (None where there are none)."""
    if not samples:
        return {"p50": None, "p99": None, "max": None}
    arr = np.fromiter(samples, dtype=np.float64, count=len(samples))
    p50, p99 = np.percentile(arr, [50, 99])
    return {"p50": round(float(p50), 4), "p99": round(float(p99), 4), "max": round(float(arr.max()), 4)}


class Metrics:
    """Counters and sample windows, written from the event loop and the writer thread."""

    def __init__(self, *, window: int = WINDOW) -> None:
        self._window = window
        self.reset()

    def reset(self) -> None:
        self.lateness_ms: deque[float] = deque(maxlen=self._window)
        self.inference_ms: deque[float] = deque(maxlen=self._window)
        self.inference_batch: deque[float] = deque(maxlen=self._window)  # games per forward pass
        self.write_ms: deque[float] = deque(maxlen=self._window)
        self.gc_pause_ms: deque[float] = deque(maxlen=self._window)
        self.gc_cpu_ms: deque[float] = deque(maxlen=self._window)
        self.gc_collections: dict[int, int] = {}
        self.ticks = 0
        self.missed_ticks = 0
        self.rows_written = 0
        self.write_failures = 0
        self.rows_rejected = 0  # refused by the database for their content, kept in the recorder's rejected file
        self.messages_dropped = 0  # server->client messages a slow reader's outbox had to drop
        self.messages_throttled = 0  # client->server messages dropped by the rate limit
        self.games_started = 0
        self.games_ended: dict[str, int] = {}
        self.since = time.time()
        self._first_write: float | None = None
        self._last_write: float | None = None

    def tick(self, *, lateness_ms: float, missed: int) -> None:
        self.ticks += 1
        self.missed_ticks += missed
        self.lateness_ms.append(lateness_ms)

    def wrote(self, *, rows: int, seconds: float) -> None:
        now = time.time()
        if self._first_write is None:
            self._first_write = now - seconds
        self._last_write = now
        self.rows_written += rows
        self.write_ms.append(seconds * 1000.0)

    def watch_gc(self) -> Callable[[], None]:
        """Time the garbage collector's pauses (they stall every game); returns the unhook function."""
        started: list[float] = []

        def callback(phase: str, info: dict[str, int]) -> None:
            # CPU time beside wall time: a pause much longer than its CPU time was the process
            # waiting for a core (other work on the machine), not the collector's own cost.
            if phase == "start":
                started[:] = [time.perf_counter(), time.thread_time()]
            elif started:
                self.gc_pause_ms.append((time.perf_counter() - started[0]) * 1000.0)
                self.gc_cpu_ms.append((time.thread_time() - started[1]) * 1000.0)
                generation = info.get("generation", 0)
                self.gc_collections[generation] = self.gc_collections.get(generation, 0) + 1

        gc.callbacks.append(callback)
        return lambda: gc.callbacks.remove(callback)

    def inferred(self, *, games: int, ms: float) -> None:
        """One forward pass of a batch of ``games`` took ``ms`` (called from the inference pool)."""
        self.inference_ms.append(ms)
        self.inference_batch.append(float(games))

    def game_ended(self, status: str) -> None:
        self.games_ended[status] = self.games_ended.get(status, 0) + 1

    def summary(self, *, live_games: int, pending_rows: int) -> dict[str, Any]:
        elapsed = max(time.time() - self.since, 1e-9)
        return {
            "since": self.since,
            "elapsed_s": round(elapsed, 3),
            "live_games": live_games,
            "games_started": self.games_started,
            "games_ended": dict(self.games_ended),
            "ticks": self.ticks,
            "missed_ticks": self.missed_ticks,
            "tick_lateness_ms": percentiles(self.lateness_ms),
            "inference_ms": percentiles(self.inference_ms),
            "inference_batch": percentiles(self.inference_batch),
            "db_write_ms": percentiles(self.write_ms),
            "gc_pause_ms": percentiles(self.gc_pause_ms),
            "gc_cpu_ms": percentiles(self.gc_cpu_ms),
            "gc_collections": {str(k): v for k, v in sorted(self.gc_collections.items())},
            "rows_written": self.rows_written,
            "rows_per_s": round(self.rows_written / elapsed, 1),
            "write_failures": self.write_failures,
            "rows_rejected": self.rows_rejected,
            "messages_dropped": self.messages_dropped,
            "messages_throttled": self.messages_throttled,
            "pending_rows": pending_rows,
        }
