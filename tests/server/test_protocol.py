"""Client messages are parsed strictly; every failure has a stable error code."""

from __future__ import annotations

import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from server.protocol import (
    ERROR_CODES,
    ActionMessage,
    PingMessage,
    ProtocolError,
    ReadyMessage,
    StateMessage,
    parse_client_message,
    server_message_adapter,
)


def _parse(data: object) -> object:
    return parse_client_message(json.dumps(data), max_bytes=4096)


def test_valid_client_messages_parse_into_their_models():
    assert isinstance(_parse({"type": "ready", "version": 1}), ReadyMessage)
    action = _parse({"type": "action", "version": 1, "seq": 3, "action": 5, "client_time": 1.5e12})
    assert action == ActionMessage(seq=3, action=5, client_time=1.5e12)
    assert isinstance(_parse({"type": "ping", "version": 1, "nonce": 9}), PingMessage)


def test_unknown_extra_fields_are_ignored_for_forward_compatibility():
    assert isinstance(_parse({"type": "ready", "version": 1, "hint": "new client"}), ReadyMessage)


@pytest.mark.parametrize(("raw", "code"), [
    ("{", "bad_json"),
    ("42", "not_an_object"),
    (json.dumps({"version": 1}), "unknown_type"),
    (json.dumps({"type": "ready"}), "unsupported_version"),
    (json.dumps({"type": "ready", "version": True}), "unsupported_version"),  # strict: true is not 1
    (json.dumps({"type": "ready", "version": 1.0}), "unsupported_version"),  # nor is 1.0
    (json.dumps({"type": "action", "version": 1, "seq": 1, "action": 6, "client_time": 0}), "invalid"),
    (json.dumps({"type": "action", "version": 1, "seq": 1, "action": -1, "client_time": 0}), "invalid"),
    (json.dumps({"type": "action", "version": 1, "seq": 1, "action": "3", "client_time": 0}), "invalid"),
    (json.dumps({"type": "action", "version": 1, "seq": -5, "action": 3, "client_time": 0}), "invalid"),
    (json.dumps({"type": "action", "version": 1, "action": 3, "client_time": 0}), "invalid"),
    (json.dumps({"type": "ping", "version": 1, "nonce": 1.5}), "invalid"),
])
def test_bad_client_messages_raise_a_protocol_error_with_a_known_code(raw, code):
    with pytest.raises(ProtocolError) as info:
        parse_client_message(raw, max_bytes=4096)
    assert info.value.code == code
    assert code in ERROR_CODES


def test_a_message_over_the_size_limit_is_refused_before_it_is_parsed():
    with pytest.raises(ProtocolError, match="too_large"):
        parse_client_message("x" * 5000, max_bytes=4096)


def test_server_messages_carry_their_type_and_version_and_round_trip():
    message = StateMessage(timestep=1, state={"players": []}, score=0.0, time_left_s=59.85, actions=[4, 5],
                           applied_seq=None)
    data = json.loads(message.model_dump_json())
    assert data["type"] == "state" and data["version"] == 1
    assert server_message_adapter.validate_python(data) == message


@settings(max_examples=300, deadline=None)
@given(st.one_of(
    st.text(max_size=300),
    st.recursive(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=20),
                 lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=10), inner, max_size=5),
                 max_leaves=20).map(json.dumps),
    st.fixed_dictionaries({"type": st.sampled_from(["ready", "action", "ping", "pong", ""]),
                           "version": st.one_of(st.just(1), st.integers(), st.text(max_size=3)),
                           "seq": st.one_of(st.integers(), st.floats(), st.text(max_size=3)),
                           "action": st.one_of(st.integers(-3, 9), st.booleans(), st.none()),
                           "nonce": st.integers(), "client_time": st.one_of(st.floats(), st.integers())}
                          ).map(json.dumps),
))
def test_any_text_either_parses_or_raises_a_protocol_error_with_a_known_code(raw):
    try:
        message = parse_client_message(raw, max_bytes=4096)
    except ProtocolError as exc:
        assert exc.code in ERROR_CODES
    else:
        assert message.type in ("ready", "action", "ping")
