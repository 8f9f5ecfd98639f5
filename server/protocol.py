"""The websocket protocol, version 1: every message either way is one of these pydantic models.

``docs/protocol.md`` is the prose version of this module. Client messages are parsed strictly
(no "3" for 3) and every failure becomes a ``ProtocolError`` with a stable code, which the
connection answers with an ``error`` message: bad input never ends a game.
"""

from __future__ import annotations

import json
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

PROTOCOL_VERSION: Literal[1] = 1
Version = Literal[1]
Action = Annotated[int, Field(ge=0, le=5)]


class ProtocolError(ValueError):
    """A client message the server cannot use; ``code`` is one of ERROR_CODES."""

    def __init__(self, code: str, detail: str) -> None:
        super().__init__(f"{code}: {detail}")
        self.code = code
        self.detail = detail


ERROR_CODES = {
    "too_large": "the message is longer than the server's limit",
    "binary": "binary frames are not part of the protocol",
    "bad_json": "the message is not valid JSON",
    "not_an_object": "the message is JSON but not an object",
    "unknown_type": "the 'type' field is missing or names no client message",
    "unsupported_version": "the 'version' field is missing or not a version this server speaks",
    "invalid": "a field is missing, of the wrong type or out of range",
    "not_running": "the message does not fit the game's current phase",
    "rate_limited": "the connection sends faster than the server's limit; excess messages are dropped",
}


class _ClientMessage(BaseModel):
    model_config = ConfigDict(strict=True, extra="ignore", frozen=True)
    version: Version = PROTOCOL_VERSION


class ReadyMessage(_ClientMessage):
    """The player is looking at the board: the round starts ticking."""

    type: Literal["ready"] = "ready"


class ActionMessage(_ClientMessage):
    """One key press: an action index 0..5 (north, south, east, west, stay, interact)."""

    type: Literal["action"] = "action"
    seq: int = Field(ge=0, le=2**31 - 1)  # client's own counter, echoed back when the press is applied
    action: Action
    client_time: float = Field(allow_inf_nan=False)  # client clock, milliseconds since the Unix epoch


class PingMessage(_ClientMessage):
    type: Literal["ping"] = "ping"
    nonce: int = Field(ge=0, le=2**53)
    client_time: float | None = Field(default=None, allow_inf_nan=False)


ClientMessage = Annotated[ReadyMessage | ActionMessage | PingMessage, Field(discriminator="type")]
_client_adapter: TypeAdapter[ReadyMessage | ActionMessage | PingMessage] = TypeAdapter(ClientMessage)
CLIENT_TYPES = ("ready", "action", "ping")


def parse_client_message(text: str | bytes, *, max_bytes: int) -> ReadyMessage | ActionMessage | PingMessage:
    """Validate one client frame; raises ProtocolError saying exactly what was wrong."""
    if isinstance(text, bytes):
        raise ProtocolError("binary", f"got a binary frame of {len(text)} bytes; send JSON text")
    if len(text) > max_bytes:
        raise ProtocolError("too_large", f"message of {len(text)} characters; the limit is {max_bytes}")
    try:
        data = json.loads(text)
    except (ValueError, RecursionError) as exc:  # RecursionError: '[[[[...' nested past the parser's depth
        raise ProtocolError("bad_json", f"not valid JSON: {str(exc)[:200] or type(exc).__name__}") from None
    if not isinstance(data, dict):
        raise ProtocolError("not_an_object", f"expected a JSON object, got {type(data).__name__}")
    kind = data.get("type")
    if kind not in CLIENT_TYPES:
        raise ProtocolError("unknown_type", f"unknown message type {kind!r}; known: {', '.join(CLIENT_TYPES)}")
    version = data.get("version")
    if type(version) is not int or version != PROTOCOL_VERSION:  # strict, like the fields: true and 1.0 are not 1
        raise ProtocolError("unsupported_version",
                            f"version {version!r} is not supported; this server speaks "
                            f"{PROTOCOL_VERSION}")
    try:
        return _client_adapter.validate_python(data)
    except ValidationError as exc:
        problems = "; ".join(f"{'.'.join(str(p) for p in e['loc'][1:]) or 'message'}: {e['msg']}"
                             for e in exc.errors(include_url=False))
        raise ProtocolError("invalid", f"invalid {kind} message: {problems}") from None


class ServerMessageBase(BaseModel):
    model_config = ConfigDict(frozen=True)
    version: Version = PROTOCOL_VERSION


class GameStartMessage(ServerMessageBase):
    """Sent once on connecting: everything a client needs to draw the board before 'ready'."""

    type: Literal["game_start"] = "game_start"
    game_id: int
    layout: str
    grid: list[str]  # rows of the terrain; '1' and '2' mark the players' start cells
    seat: int  # the player index (0 or 1) the human controls
    colours: list[str]  # hat colour of player 0 and player 1
    agent_label: str  # what the participant is told about the partner (blinded)
    tick_ms: float
    round_steps: int
    state: dict[str, Any]  # the initial state, as overcooked-ai's OvercookedState.to_dict()


class StateMessage(ServerMessageBase):
    """Sent after every tick."""

    type: Literal["state"] = "state"
    timestep: int  # steps played so far (1 after the first tick)
    state: dict[str, Any]
    score: float
    time_left_s: float
    actions: list[int]  # the joint action just applied, by player index
    applied_seq: int | None  # seq of the human's key press applied in this tick, if one was


class RoundEndMessage(ServerMessageBase):
    """Sent once every played step is in the database; the server closes the socket after it."""

    type: Literal["round_end"] = "round_end"
    game_id: int
    reason: str  # a RoundStatus value: completed, disconnected, abandoned, interrupted, ...
    score: float
    steps_played: int


class ActionDroppedMessage(ServerMessageBase):
    """A key press that will never be applied, and why (the buffer is full, or the round is over)."""

    type: Literal["action_dropped"] = "action_dropped"
    seq: int
    reason: Literal["buffer_full", "not_running"]


class PongMessage(ServerMessageBase):
    type: Literal["pong"] = "pong"
    nonce: int
    client_time: float | None
    server_time: float  # server clock, milliseconds since the Unix epoch


class ErrorMessage(ServerMessageBase):
    type: Literal["error"] = "error"
    code: str  # one of ERROR_CODES
    detail: str


ServerMessage = Annotated[GameStartMessage | StateMessage | RoundEndMessage | ActionDroppedMessage
                          | PongMessage | ErrorMessage, Field(discriminator="type")]
server_message_adapter: TypeAdapter[GameStartMessage | StateMessage | RoundEndMessage | ActionDroppedMessage
                                    | PongMessage | ErrorMessage] = TypeAdapter(ServerMessage)
