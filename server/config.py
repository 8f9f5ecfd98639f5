"""The one settings object of the study server, read from ``E3T_*`` environment variables."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from study.protocol import PAPER_PROTOCOL

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CHECKPOINT_DIR = REPO_ROOT / "agents" / "checkpoints"


class Settings(BaseSettings):
    """Everything a deployment may change; the defaults run a local study from a fresh clone."""

    model_config = SettingsConfigDict(env_prefix="E3T_", extra="ignore")

    database_url: str = "sqlite:///study.db"
    """SQLAlchemy URL; a relative SQLite path is relative to the working directory.
    PostgreSQL: ``postgresql+psycopg://user@host:5432/db``."""
    checkpoint_dir: Path = DEFAULT_CHECKPOINT_DIR
    """Every ``*.safetensors`` file here is loaded as an agent at start-up (a missing folder is fine)."""
    tick_ms: float = Field(default=150.0, ge=1.0, le=2000.0)
    """Length of one game step; 150 ms is the 2019 data's ~6.7 steps a second."""
    round_steps: int = Field(default=400, ge=1, le=100_000)
    """Steps in one round (400 at 150 ms is one minute)."""
    admin_user: str = "admin"
    admin_password: str = "change-me"
    """Replace in any real deployment; the server logs a warning while it is the default."""
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=0, le=65535)

    input_buffer: int = Field(default=2, ge=1, le=16)
    """Key presses a game holds between ticks; see docs/protocol.md for which press wins."""
    outbox_size: int = Field(default=64, ge=2, le=4096)
    """Server->client messages queued per connection before old state messages are dropped."""
    max_message_bytes: int = Field(default=4096, ge=256)
    """Client messages longer than this are refused with an error (the game goes on)."""
    ws_max_size: int = Field(default=2 * 1024 * 1024, ge=1024)
    """Frames above this close the websocket at the transport level (uvicorn's limit)."""
    ws_per_message_deflate: bool = False
    """Compress websocket messages. Off: a state is a few hundred bytes, and compressing every
    one cost about a sixth of the server's CPU at 100 games (profiled)."""
    ready_timeout_s: float = Field(default=300.0, gt=0)
    """A connected client that never sends ``ready`` ends its round as 'abandoned' after this."""
    flush_interval_s: float = Field(default=0.25, gt=0, le=1.0)
    """Steps are written at least this often (and at round end): a crash loses at most this much."""
    max_pending_rows: int = Field(default=200_000, ge=10)
    """If the database falls this far behind, running rounds end as 'storage_error' instead of
    buffering without bound."""
    rejected_rows_file: Path = Path("rejected_rows.jsonl")
    """Where rows the database refuses for their content (not for an outage) are kept, one JSON object a
    line with the error, so that one bad row does not block every later write (``server.recorder``)."""
    write_batch_rows: int = Field(default=5000, ge=1)
    """Most step rows one transaction writes: a backlog that built up while the database was away
    goes in several short transactions, not one long one that games' round ends wait behind."""
    ws_rate_per_s: float = Field(default=20.0, gt=0)
    """Client messages a connection may send per second, sustained (a browser sends one per key
    press and a ping a second), and never less than two a tick; faster ones are dropped, see
    server/throttle.py."""
    ws_burst: int = Field(default=40, ge=1)
    """Messages a connection may send at once above the sustained rate."""
    ws_flood_close_after: int = Field(default=200, ge=1)
    """A connection that has had this many messages dropped for the rate is closed (code 4429)."""
    inference_threads: int = Field(default=2, ge=1, le=64)
    """Worker threads for checkpoint agents' inference (scripted agents act inline)."""
    inference_batch_ms: float = Field(default=2.0, ge=0, le=50)
    """Games of the same checkpoint agent that ask for an action within this window share one forward
    pass (``server.batcher``); 0 turns batching off. Each game asks a tick ahead, so a few ms cost nothing."""
    torch_threads: int = Field(default=1, ge=1, le=64)
    """torch intra-op threads while serving: one sample per call gains nothing from more, and
    they would fight the inference pool and the event loop for the cores."""
    switch_interval_s: float = Field(default=0.001, gt=0, le=0.1)
    """Python's GIL switch interval while serving: shorter than the default 5 ms so that the
    database and inference threads cannot delay a tick by a whole interval."""
    gc_thresholds: tuple[int, int, int] = (700, 10, 1000)
    """The garbage collector's thresholds while serving (Python's are 700, 10, 10). A full
    collection walks everything the process holds and stalls every game's tick (50 ms at 50
    participants, measured by ``e3t-study load``); the third raised to 1000 makes it about a
    hundred times rarer. Almost nothing the server makes is cyclic, so garbage does not pile up."""
    recover_on_start: bool = True
    """At start-up, mark rounds a previous process left running as interrupted. Turn off when
    several server processes share one database (each would see the others' live rounds)."""
    log_level: Literal["debug", "info", "warning", "error"] = "info"

    # -- the study (issue 7) -----------------------------------------------------------------
    protocol: Path = PAPER_PROTOCOL
    """The study protocol file (``study/protocols/*.toml``); the paper's study by default."""
    study_round_steps: int | None = Field(default=None, ge=1, le=100_000)
    """Replace the protocol's round and tutorial length (tests, demos); logged as a warning."""
    study_tick_ms: int | None = Field(default=None, ge=1, le=2000)
    """Replace the protocol's tick (tests, demos); logged as a warning."""
    agent_map: dict[str, str] = Field(default_factory=dict)
    """Logical agent -> registry agent for every layout, e.g. ``{"e3t": "random"}`` (development, tests).
    Without an entry a logical agent is the registry agent of that name, or the checkpoint whose
    header has that ``algorithm`` and the round's ``layout``."""
    admin_password_hash: str | None = None
    """``scrypt$n$r$p$salt$hash`` (``e3t-study hash-password``); when set, ``admin_password`` is not used."""
    admin_session_hours: float = Field(default=12.0, gt=0, le=24 * 30)
    """How long an admin login lasts."""
    cookie_secure: bool = False
    """Mark the admin cookies ``Secure`` (set behind HTTPS)."""
    open_games: bool = False
    """Let anyone create games with ``POST /api/games`` (demos, the /play page, load tests);
    otherwise it needs the admin login. Never on in a study: participants get games from the flow."""
