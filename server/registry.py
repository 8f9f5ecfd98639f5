"""The agents a server can put in a game: scripted partners plus every checkpoint in a folder.

Checkpoints are loaded once at start-up through ``agents.checkpoint.load_policy``. A file that
does not load is refused with one log line naming it and the reason; it never stops the
server, and the scripted agents are always there (the tutorial and tests need them).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from agents.policy import Policy, ScriptedPolicy

log = logging.getLogger(__name__)

Loader = Callable[[Path], Policy]
CHECKPOINT_SUFFIX = ".safetensors"


@dataclass(frozen=True)
class Refusal:
    """A checkpoint file that was not loaded, kept so the admin API can show why."""

    path: str
    reason: str


def default_loader() -> Loader | None:
    """``agents.checkpoint.load_policy``, or None while that module does not exist yet."""
    try:
        from agents.checkpoint import load_policy
    except ImportError as exc:
        log.warning("agents.checkpoint is not importable (%s); serving scripted agents only", exc)
        return None
    return load_policy


PARTIAL_FOLDER = "partial"  # agents/checkpoints/partial/: resumable state of stopped runs


class AgentRegistry:
    """Agents by name; ``get`` raises KeyError with the known names."""

    def __init__(self) -> None:
        self._policies: dict[str, Policy] = {}
        self.refused: list[Refusal] = []
        for kind in ScriptedPolicy.KINDS:
            self.add(ScriptedPolicy(kind))

    @classmethod
    def from_folder(cls, folder: Path, *, loader: Loader | None) -> AgentRegistry:
        """Scripted agents plus every loadable ``*.safetensors`` file under ``folder`` (sorted by path)."""
        registry = cls()
        if not folder.is_dir():
            log.info("checkpoint folder %s does not exist; serving scripted agents only", folder)
            return registry
        root = folder.resolve()
        files = []
        unfinished: dict[Path, int] = {}  # run folder under partial/ -> checkpoints skipped
        for path in sorted(folder.rglob(f"*{CHECKPOINT_SUFFIX}")):
            parts = path.relative_to(folder).parts
            if PARTIAL_FOLDER in parts[:-1]:
                # Unfinished training runs kept so they can resume: not agents to put in front of people.
                run = folder.joinpath(*parts[:parts.index(PARTIAL_FOLDER) + 2])
                unfinished[run] = unfinished.get(run, 0) + 1
                continue
            # A link (to a file, or a linked folder on the way) may point anywhere: only what
            # really lies inside the checkpoint folder is loaded.
            if not path.resolve().is_relative_to(root):
                registry._refuse(path, f"it resolves to {path.resolve()}, outside the checkpoint folder {root}")
            elif path.is_file():
                files.append(path)
        for run, count in unfinished.items():
            log.info("skipping %s: an unfinished run (%d checkpoint%s)", run, count, "" if count == 1 else "s")
        if loader is None:
            for path in files:
                registry._refuse(path, "no checkpoint loader (agents.checkpoint is missing)")
            return registry
        for path in files:
            try:
                policy = loader(path)
            except Exception as exc:  # any failure of one file must not stop the others or the server
                registry._refuse(path, f"{type(exc).__name__}: {exc}")
                continue
            if policy.info.name in registry._policies:
                registry._refuse(path, f"agent name {policy.info.name!r} is already taken")
                continue
            registry.add(policy)
            log.info("loaded agent %s (%s, layout %s) from %s", policy.info.name, policy.info.algorithm,
                     policy.info.layout or "any", path)
        return registry

    def _refuse(self, path: Path, reason: str) -> None:
        log.error("refused checkpoint %s: %s", path, reason)
        self.refused.append(Refusal(path=str(path), reason=reason))

    def add(self, policy: Policy) -> None:
        if policy.info.name in self._policies:
            raise ValueError(f"agent name {policy.info.name!r} is already registered")
        self._policies[policy.info.name] = policy

    def get(self, name: str) -> Policy:
        try:
            return self._policies[name]
        except KeyError:
            raise KeyError(f"unknown agent {name!r}; known agents: {', '.join(self.names())}") from None

    def names(self) -> list[str]:
        return sorted(self._policies)

    def __iter__(self) -> Iterator[Policy]:
        return iter(self._policies[name] for name in self.names())

    def __len__(self) -> int:
        return len(self._policies)
