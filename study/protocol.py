"""A study protocol: a TOML file loaded into frozen dataclasses and validated once, at load time.

The server reads everything a study varies from here (layouts, agents and their blinded labels,
repeats, round length, tutorial, questionnaire, consent text, counterbalancing, what to do with
a round cut short by a disconnect), so a new study is a new TOML file, not new code. Every error
names the file, the key and what is wrong, because the person who reads it is a researcher
editing that file. Unknown keys are refused so a misspelt key never silently falls back to a default.
"""

from __future__ import annotations

import difflib
import hashlib
import re
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, cast

from agents.overcooked.layouts import available_layouts

PROTOCOL_DIR = Path(__file__).with_name("protocols")
PAPER_PROTOCOL = PROTOCOL_DIR / "paper.toml"

DisconnectRule = Literal["replay", "skip"]
DISCONNECT_RULES: tuple[str, ...] = ("replay", "skip")
Scheme = Literal["balanced_latin_square", "random"]
SCHEMES: tuple[str, ...] = ("balanced_latin_square", "random")
WithinLayout = Literal["alternate", "blocked"]
WITHIN_LAYOUT: tuple[str, ...] = ("alternate", "blocked")
# Tutorial partners the server knows besides the study's own agents: "stay" never moves.
BUILTIN_TUTORIAL_PARTNERS: tuple[str, ...] = ("stay",)
AGENT_PLACEHOLDER = "{agent}"

_NAME = re.compile(r"^[a-z][a-z0-9_.\-]*$")  # "." for checkpoint names such as e3t_..._eps0.5_s0
_COLOUR = re.compile(r"^#[0-9a-fA-F]{6}$")


class ProtocolError(ValueError):
    """A protocol file that cannot be used; the message names the file, the key and the problem."""


@dataclass(frozen=True)
class AgentSpec:
    """One agent of the study, as the server resolves it and as participants see it."""

    name: str
    """Logical agent name (e.g. "e3t"); the server maps it to a checkpoint per layout."""
    label: str
    """Blinded label shown to participants (e.g. "Agent A")."""
    colour: str
    """Colour of the agent's chef and label, "#rrggbb"."""


@dataclass(frozen=True)
class Tutorial:
    """The practice round played before the study rounds; it is not analysed."""

    layout: str
    partner: str
    """"stay" (a partner that never moves) or the name of one of the study's agents."""
    steps: int
    instructions: str


@dataclass(frozen=True)
class LikertItem:
    """A rating asked once per agent after each layout; ``text`` contains "{agent}"."""

    id: str
    text: str
    scale: int
    """Number of points; answers are the integers 1..scale."""
    labels: tuple[str, ...]
    """Either one label per point or two anchors (lowest, highest)."""

    def text_for(self, label: str) -> str:
        """The question as shown for one agent's blinded label."""
        return self.text.replace(AGENT_PLACEHOLDER, label)


@dataclass(frozen=True)
class PreferenceQuestion:
    """Which agent the participant preferred on the layout just played; answered with a label."""

    id: str
    text: str
    allow_no_preference: bool
    """Whether "no preference" is an accepted answer (sent as null)."""


@dataclass(frozen=True)
class FreeTextItem:
    """An optional comment box."""

    id: str
    text: str
    required: bool
    max_length: int


@dataclass(frozen=True)
class Questionnaire:
    """Asked after the last round of each layout."""

    likert: tuple[LikertItem, ...]
    preference: PreferenceQuestion | None
    free_text: FreeTextItem | None

    @property
    def item_ids(self) -> tuple[str, ...]:
        ids = [item.id for item in self.likert]
        if self.preference is not None:
            ids.append(self.preference.id)
        if self.free_text is not None:
            ids.append(self.free_text.id)
        return tuple(ids)


@dataclass(frozen=True)
class Counterbalancing:
    """How each participant's order is drawn (see ``study.counterbalance``)."""

    scheme: Scheme
    """"balanced_latin_square" (Williams design over layouts, rotated agent orders and seats) or "random"."""
    seed: int
    """Recorded with every assignment; permutes which concrete orders the design's rows map to."""
    within_layout: WithinLayout
    """"alternate" plays the agent order once per repeat (A B A B A B); "blocked" plays A A A B B B."""


@dataclass(frozen=True)
class Protocol:
    """A validated study protocol."""

    name: str
    title: str
    layouts: tuple[str, ...]
    agents: tuple[AgentSpec, ...]
    repeats: int
    """How many rounds each participant plays with each (agent, layout)."""
    round_steps: int
    tick_ms: int
    tutorial: Tutorial
    questionnaire: Questionnaire
    consent_text: str
    counterbalancing: Counterbalancing
    on_disconnect: DisconnectRule
    """What happens to a round cut short by a disconnect: played again from the start, or skipped."""
    max_replays: int
    """With "replay": after this many interrupted attempts of one round, the round is skipped."""
    source: str
    """Path of the file the protocol was read from."""
    sha256: str
    """SHA-256 of the file's bytes, stored with each assignment so a changed protocol is noticed."""

    @property
    def n_rounds(self) -> int:
        return len(self.layouts) * len(self.agents) * self.repeats

    @property
    def round_seconds(self) -> float:
        return self.round_steps * self.tick_ms / 1000.0

    @property
    def agent_names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.agents)

    def agent(self, name: str) -> AgentSpec:
        for spec in self.agents:
            if spec.name == name:
                return spec
        raise KeyError(f"protocol {self.name!r} has no agent {name!r}; agents: {', '.join(self.agent_names)}")


def load_protocol(path: str | Path = PAPER_PROTOCOL) -> Protocol:
    """Read and validate a protocol file (the paper's protocol by default)."""
    path = Path(path)
    if not path.is_file():
        shipped = ", ".join(sorted(p.name for p in PROTOCOL_DIR.glob("*.toml")))
        raise ProtocolError(f"{path}: protocol file does not exist "
                            f"(shipped protocols in {PROTOCOL_DIR}: {shipped})")
    raw = path.read_bytes()
    return parse_protocol(raw.decode("utf-8"), source=str(path), sha256=hashlib.sha256(raw).hexdigest())


def shipped_protocols() -> dict[str, Path]:
    """The protocol files shipped with the package, by file stem."""
    return {p.stem: p for p in sorted(PROTOCOL_DIR.glob("*.toml"))}


def parse_protocol(text: str, *, source: str = "<string>", sha256: str | None = None) -> Protocol:
    """Validate protocol TOML text; ``source`` is the name used in error messages."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProtocolError(f"{source}: not valid TOML: {exc}") from exc
    if sha256 is None:
        sha256 = hashlib.sha256(text.encode("utf-8")).hexdigest()
    top = _Table(data, source=source, key="")
    study = top.table("study")
    rounds = top.table("rounds")
    tutorial_t = top.table("tutorial")
    consent = top.table("consent")
    cb = top.table("counterbalancing")
    q = top.table("questionnaire")
    agents_raw = top.array_of_tables("agents")
    top.done()

    name = study.name("name")
    title = study.string("title", default=name)
    study.done()

    known_layouts = available_layouts()
    layouts = rounds.string_list("layouts")
    for i, layout in enumerate(layouts):
        if layout not in known_layouts:
            rounds.fail(f"layouts[{i}]", f"unknown layout {layout!r}; known layouts: "
                                        f"{', '.join(known_layouts)}")
    if not layouts:
        rounds.fail("layouts", "needs at least one layout")
    _unique(rounds, "layouts", layouts)
    repeats = rounds.integer("repeats", minimum=1)
    round_steps = rounds.integer("steps", minimum=1)
    tick_ms = rounds.integer("tick_ms", minimum=1)
    on_disconnect = rounds.choice("on_disconnect", DISCONNECT_RULES)
    max_replays = rounds.integer("max_replays", minimum=0, default=2)
    rounds.done()

    agents: list[AgentSpec] = []
    for table in agents_raw:
        agents.append(AgentSpec(name=table.name("name"), label=table.string("label"),
                                colour=table.string("colour", pattern=_COLOUR, pattern_doc='"#rrggbb"')))
        table.done()
    if not agents:
        top.fail("agents", "needs at least one [[agents]] table")
    _unique(top, "agents[].name", [a.name for a in agents])
    _unique(top, "agents[].label", [a.label for a in agents])
    _unique(top, "agents[].colour", [a.colour.lower() for a in agents])

    t_layout = tutorial_t.string("layout")
    if t_layout not in known_layouts:
        tutorial_t.fail("layout", f"unknown layout {t_layout!r}; known layouts: {', '.join(known_layouts)}")
    partners = BUILTIN_TUTORIAL_PARTNERS + tuple(a.name for a in agents)
    tutorial = Tutorial(layout=t_layout, partner=tutorial_t.choice("partner", partners),
                        steps=tutorial_t.integer("steps", minimum=1),
                        instructions=tutorial_t.string("instructions", default=""))
    tutorial_t.done()

    consent_text = consent.string("text")
    if not consent_text.strip():
        consent.fail("text", "is empty; participants must be shown what they consent to")
    consent.done()

    scheme = cb.choice("scheme", SCHEMES)
    seed = cb.integer("seed", minimum=0)
    within_layout = cb.choice("within_layout", WITHIN_LAYOUT, default="alternate")
    counterbalancing = Counterbalancing(scheme=cast(Scheme, scheme), seed=seed,
                                        within_layout=cast(WithinLayout, within_layout))
    cb.done()

    questionnaire = _questionnaire(q, n_agents=len(agents))
    return Protocol(name=name, title=title, layouts=tuple(layouts), agents=tuple(agents), repeats=repeats,
                    round_steps=round_steps, tick_ms=tick_ms, tutorial=tutorial, questionnaire=questionnaire,
                    consent_text=consent_text, counterbalancing=counterbalancing,
                    on_disconnect=cast(DisconnectRule, on_disconnect), max_replays=max_replays, source=source,
                    sha256=sha256)


def _questionnaire(q: _Table, *, n_agents: int) -> Questionnaire:
    likert: list[LikertItem] = []
    for table in q.array_of_tables("likert"):
        scale = table.integer("scale", minimum=2, maximum=11)
        text = table.string("text")
        if AGENT_PLACEHOLDER not in text:
            table.fail("text", f"must contain {AGENT_PLACEHOLDER} (the item is asked once per agent, "
                               f"with the agent's blinded label in its place)")
        labels = table.string_list("labels")
        if len(labels) not in (2, scale):
            table.fail("labels", f"has {len(labels)} labels; give {scale} (one per point) or 2 (the anchors)")
        likert.append(LikertItem(id=table.name("id"), text=text, scale=scale, labels=tuple(labels)))
        table.done()
    preference = None
    if q.has("preference"):
        p = q.table("preference")
        preference = PreferenceQuestion(id=p.name("id"), text=p.string("text"),
                                        allow_no_preference=p.boolean("allow_no_preference", default=False))
        p.done()
        if n_agents < 2:
            q.fail("preference", "a preference question needs at least two agents")
    free_text = None
    if q.has("free_text"):
        f = q.table("free_text")
        free_text = FreeTextItem(id=f.name("id"), text=f.string("text"),
                                 required=f.boolean("required", default=False),
                                 max_length=f.integer("max_length", minimum=1, default=2000))
        f.done()
    q.done()
    questionnaire = Questionnaire(likert=tuple(likert), preference=preference, free_text=free_text)
    if not questionnaire.item_ids:
        q.fail("", "has no items; give [[questionnaire.likert]], [questionnaire.preference] "
                   "or [questionnaire.free_text]")
    _unique(q, "item ids", list(questionnaire.item_ids))
    return questionnaire


def _unique(table: _Table, key: str, values: list[str]) -> None:
    seen: set[str] = set()
    for v in values:
        if v in seen:
            table.fail(key, f"{v!r} appears more than once")
        seen.add(v)


class _Table:
    """A TOML table being read: typed getters that fail with the file and dotted key, and a leftover check."""

    def __init__(self, data: Mapping[str, Any], *, source: str, key: str) -> None:
        self._data = data
        self._source = source
        self._key = key
        self._used: set[str] = set()

    def _path(self, key: str) -> str:
        if not key:
            return self._key or "<top level>"
        return f"{self._key}.{key}" if self._key else key

    def fail(self, key: str, problem: str) -> None:
        raise ProtocolError(f"{self._source}: {self._path(key)}: {problem}")

    def has(self, key: str) -> bool:
        return key in self._data

    def _get(self, key: str, default: Any, kind: str) -> Any:
        self._used.add(key)
        if key not in self._data:
            if default is _MISSING:
                self.fail(key, f"is missing (expected {kind}){_did_you_mean(key, self._data)}")
            return default
        return self._data[key]

    def table(self, key: str) -> _Table:
        value = self._get(key, _MISSING, "a table")
        if not isinstance(value, dict):
            self.fail(key, f"must be a table, got {_kind(value)}")
        return _Table(value, source=self._source, key=self._path(key))

    def array_of_tables(self, key: str) -> list[_Table]:
        value = self._get(key, [], "an array of tables")
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            self.fail(key, f"must be an array of tables ([[{self._path(key)}]]), got {_kind(value)}")
        return [_Table(v, source=self._source, key=f"{self._path(key)}[{i}]") for i, v in enumerate(value)]

    def string(self, key: str, *, default: Any = None, pattern: re.Pattern[str] | None = None,
               pattern_doc: str = "") -> str:
        value = self._get(key, _MISSING if default is None else default, "a string")
        if not isinstance(value, str):
            self.fail(key, f"must be a string, got {_kind(value)}")
        if pattern is not None and not pattern.match(value):
            self.fail(key, f"{value!r} is not of the form {pattern_doc}")
        return value

    def name(self, key: str) -> str:
        return self.string(key, pattern=_NAME, pattern_doc="lower-case letters, digits, '_', '.' or '-', "
                                                            "starting with a letter")

    def choice(self, key: str, options: tuple[str, ...], *, default: str | None = None) -> str:
        value = self.string(key, default=default)
        if value not in options:
            self.fail(key, f"{value!r} is not one of {', '.join(repr(o) for o in options)}")
        return value

    def integer(self, key: str, *, minimum: int | None = None, maximum: int | None = None,
                default: int | None = None) -> int:
        value = self._get(key, _MISSING if default is None else default, "an integer")
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(key, f"must be an integer, got {_kind(value)}")
        if minimum is not None and value < minimum:
            self.fail(key, f"is {value}; must be at least {minimum}")
        if maximum is not None and value > maximum:
            self.fail(key, f"is {value}; must be at most {maximum}")
        return int(value)

    def boolean(self, key: str, *, default: bool) -> bool:
        value = self._get(key, default, "true or false")
        if not isinstance(value, bool):
            self.fail(key, f"must be true or false, got {_kind(value)}")
        return bool(value)

    def string_list(self, key: str) -> list[str]:
        value = self._get(key, _MISSING, "an array of strings")
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            self.fail(key, f"must be an array of strings, got {_kind(value)}")
        return list(value)

    def done(self) -> None:
        """Refuse keys nobody read: they are typos or options this version does not have."""
        extra = sorted(set(self._data) - self._used)
        if extra:
            known = ", ".join(sorted(self._used)) or "none"
            hint = _did_you_mean(extra[0], self._used)
            self.fail(extra[0], f"unknown key{hint} (known keys here: {known})")


_MISSING = object()


def _did_you_mean(key: str, candidates: Iterable[str]) -> str:
    close = difflib.get_close_matches(key, list(candidates), n=1)
    return f"; did you mean {close[0]!r}?" if close else ""


def _kind(value: Any) -> str:
    return {str: "a string", int: "an integer", float: "a number", bool: "a boolean", list: "an array",
            dict: "a table"}.get(type(value), type(value).__name__) + f" ({value!r})"[:60]
