"""A cache of played evaluation games, so that redrawing the figures replays only what changed.

``python -m agents figures`` evaluates every shipped agent with H_proxy and with each other: about
6 minutes on this machine, most of it for agents that did not change since the last call. Each
evaluation task (agent, partner, layout, seat, seed, with the game settings) is one entry.

The key hashes everything that decides the games, so a changed input misses and is replayed, never
reused stale:

- the bytes of both checkpoint files, or a scripted policy's kind;
- the layout's grid and recipe tables;
- episodes and horizon;
- the source of the code that plays them: the engine and encodings, the policies and their loader, the
  play loop and the harness (``CODE_FILES``);
- ``KEY_FORMAT``, the version of how an entry is keyed and stored.

This module is not in ``CODE_FILES``: it decides where games are kept, not how they are played, so
editing it keeps the entries (and the committed pack). Bump ``KEY_FORMAT`` when a change here would make
old entries wrong.

Contestants with neither a file nor a scripted kind (test doubles built in code) are never cached.
Labels (names, methods, training hours) are not part of an entry: they are filled in from the task, so
a renamed checkpoint keeps its entry. Entries are written atomically; a corrupt one is replayed.

Packing: the cache lives under ``runs/`` and a fresh clone starts without it, so the first redraw
replays every game (over an hour on a 2-core machine). ``pack`` writes the entries one call used into
two gzipped CSVs with a ``cache_key`` column, small enough to commit beside the figures; ``unpack`` puts
them back. A hit touches its entry, so "used since" is the entry file's modification time.
"""

from __future__ import annotations

import gzip
import hashlib
import json
import os
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import pandas as pd

from agents.atomic_file import atomic_write
from agents.checkpoint import file_sha256
from agents.overcooked.layouts import Layout
from agents.policy import ScriptedPolicy

AGENTS_DIR = Path(__file__).resolve().parent
# The code a game's outcome depends on; editing any of it invalidates every entry.
CODE_FILES = ("overcooked/**/*.py", "play.py", "policy.py", "checkpoint.py", "networks.py", "evaluate.py",
              "e3t_policy.py", "bc.py")
KEY_FORMAT = 2  # 1: the digest also hashed this module
PACK_KEY = "cache_key"  # the column that says which entry a packed row belongs to
CACHE_ENV = "E3T_EVAL_CACHE"  # where the commands' cache lives when --cache is not given (tests point it away)


def default_cache() -> Path:
    return Path(os.environ.get(CACHE_ENV, "runs/eval_cache"))


def code_paths() -> list[Path]:
    """The files ``CODE_FILES`` names, in the order the digest reads them."""
    return [path for pattern in CODE_FILES for path in sorted(AGENTS_DIR.glob(pattern))]


@cache
def code_digest() -> str:
    digest = hashlib.sha256()
    for path in code_paths():
        digest.update(str(path.relative_to(AGENTS_DIR)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


@cache
def _file_digest(path: str, size: int, mtime_ns: int) -> str:
    """``file_sha256`` once per file version (size and mtime are part of the cache key, not used)."""
    return file_sha256(path)


def contestant_identity(path: str | None, policy: object) -> str | None:
    """What makes a contestant play as it does: its file's hash (and ":greedy" where it takes its most likely
    action instead of sampling), a scripted kind, or None (uncacheable)."""
    if path is not None:
        stat = os.stat(path)
        identity = "file:" + _file_digest(str(Path(path).resolve()), stat.st_size, stat.st_mtime_ns)
        return identity + ":greedy" if getattr(policy, "deterministic", False) else identity
    if isinstance(policy, ScriptedPolicy):
        return "scripted:" + policy.kind
    return None


def layout_identity(layout: Layout) -> str:
    return json.dumps({"grid": layout.grid, "soup_value": layout.soup_value.tolist(),
                       "soup_time": layout.soup_time.tolist()})


def _write_csv_atomically(frame: pd.DataFrame, final: Path) -> None:
    """Write to a temporary file and rename it, so that a killed call leaves the old file or the new one.
    A ``.gz`` name is gzipped with a zero header time: the same games give the same bytes."""
    with atomic_write(final) as tmp:
        if final.suffix == ".gz":  # gzip.compress stores no file name (a temporary one would vary)
            tmp.write_bytes(gzip.compress(frame.to_csv(index=False).encode(), mtime=0))
        else:
            frame.to_csv(tmp, index=False)


@dataclass(frozen=True)
class CachedGames:
    games: pd.DataFrame  # the task's GAME_COLUMNS rows, labels as stored
    handovers: pd.DataFrame  # its HANDOVER_COLUMNS rows


class EvalCache:
    """Entries under ``root``: ``<key>.games.csv`` and ``<key>.handovers.csv``."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.hits = 0
        self.misses = 0

    def key(self, *, agent: str, partner: str, layout: Layout, seat: int, seed: int, episodes: int,
            horizon: int) -> str:
        text = json.dumps({"agent": agent, "partner": partner, "layout": layout_identity(layout), "seat": seat,
                           "seed": seed, "episodes": episodes, "horizon": horizon, "code": code_digest(),
                           "format": KEY_FORMAT})
        return hashlib.sha256(text.encode()).hexdigest()[:32]

    def load(self, key: str, *, games_columns: list[str], handovers_columns: list[str]) -> CachedGames | None:
        """The entry, or None (a miss) when it is absent, unreadable or lacks one of the columns."""
        entry = self._read(key)
        if (entry is None or entry.games.empty or not set(games_columns) <= set(entry.games.columns)
                or not set(handovers_columns) <= set(entry.handovers.columns)):
            self.misses += 1
            return None
        self.hits += 1
        os.utime(self.root / f"{key}.games.csv")  # marks it used, for pack(since=...)
        return entry

    def _read(self, key: str) -> CachedGames | None:
        games, handovers = self.root / f"{key}.games.csv", self.root / f"{key}.handovers.csv"
        if not (games.is_file() and handovers.is_file()):
            return None
        try:
            return CachedGames(pd.read_csv(games), pd.read_csv(handovers))
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError):
            return None

    def store(self, key: str, games: pd.DataFrame, handovers: pd.DataFrame) -> None:
        self.root.mkdir(parents=True, exist_ok=True)
        for suffix, frame in (("handovers", handovers), ("games", games)):  # games last: it marks the entry whole
            _write_csv_atomically(frame, self.root / f"{key}.{suffix}.csv")

    def pack(self, folder: Path, *, since: float) -> int:
        """Write the entries used (read or stored) at or after ``since`` (a ``time.time()``) into
        ``folder/games.csv.gz`` and ``folder/handovers.csv.gz``; returns how many entries."""
        keys = sorted(path.name.removesuffix(".games.csv") for path in self.root.glob("*.games.csv")
                      if path.stat().st_mtime >= since)
        entries = [(key, entry) for key in keys if (entry := self._read(key)) is not None]
        folder.mkdir(parents=True, exist_ok=True)
        for suffix in ("handovers", "games"):
            frames = [getattr(entry, suffix).assign(**{PACK_KEY: key}) for key, entry in entries]
            packed = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=[PACK_KEY])
            _write_csv_atomically(packed[[PACK_KEY, *packed.columns.drop(PACK_KEY)]], folder / f"{suffix}.csv.gz")
        return len(entries)

    def unpack(self, folder: Path) -> int:
        """Store the entries packed in ``folder`` that the cache lacks; returns how many. They are dated
        to the epoch, so a later ``pack`` keeps only those that were used again."""
        games_path, handovers_path = folder / "games.csv.gz", folder / "handovers.csv.gz"
        if not (games_path.is_file() and handovers_path.is_file()):
            return 0
        try:
            games, handovers = pd.read_csv(games_path), pd.read_csv(handovers_path)
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, OSError, EOFError) as exc:
            raise ValueError(f"{folder}: the packed evaluation cache cannot be read ({exc}); delete it "
                             "to replay the games") from exc
        if PACK_KEY not in games.columns or PACK_KEY not in handovers.columns:
            raise ValueError(f"{folder}: the packed evaluation cache has no {PACK_KEY} column")
        handovers_by_key = dict(tuple(handovers.groupby(PACK_KEY)))
        stored, empty = 0, handovers.iloc[:0]
        for key, rows in games.groupby(PACK_KEY):
            if (self.root / f"{key}.games.csv").is_file():
                continue
            self.store(str(key), rows.drop(columns=PACK_KEY),
                       handovers_by_key.get(key, empty).drop(columns=PACK_KEY))
            os.utime(self.root / f"{key}.games.csv", (0, 0))
            stored += 1
        return stored
