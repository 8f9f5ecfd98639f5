"""The checkpoint format that training writes and evaluation and the server load.

One ``.safetensors`` file per policy: the weights, plus a JSON header stored in the
safetensors metadata under ``"e3t_header"`` (algorithm, layout, rules, seat handling,
observation-encoding version, network config, training steps, metrics, code version). One
file means the weights and their description can never drift apart. Writes are atomic.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import json
import os
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from agents.overcooked.encoding import FEATURES_VERSION, LOSSLESS_VERSION

if TYPE_CHECKING:
    import torch

    from agents.policy import Policy

FORMAT_VERSION = 1
HEADER_KEY = "e3t_header"
KNOWN_ENCODINGS = (LOSSLESS_VERSION, FEATURES_VERSION)
# algorithm -> "module:function(header, tensors) -> Policy": the module that plays that method's checkpoints.
POLICY_LOADERS: dict[str, str] = {
    "e3t": "agents.e3t_policy:policy_from_checkpoint",
    "sp": "agents.e3t_policy:policy_from_checkpoint",
    "mep": "agents.e3t_policy:policy_from_checkpoint",
    "fcp": "agents.e3t_policy:policy_from_checkpoint",
    "pbt": "agents.e3t_policy:policy_from_checkpoint",
    "bc": "agents.bc:policy_from_checkpoint",
}


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; the message names the file and the reason."""

    def __init__(self, path: str | Path, reason: str) -> None:
        super().__init__(f"{path}: {reason}")
        self.path = str(path)
        self.reason = reason


@dataclass(frozen=True)
class CheckpointHeader:
    """Everything needed to rebuild and judge a policy without reading its weights."""

    algorithm: str  # key of POLICY_LOADERS
    layout: str  # layout name the policy was trained on
    encoding: str  # observation-encoding version, e.g. "lossless-v1"
    network: dict[str, Any]  # constructor arguments of the network(s)
    rules: str = "paper"  # engine rule set it was trained under
    seat_handling: str = "both"  # "both": trained in either player index; "0"/"1": one seat only
    steps: int = 0  # environment steps of training
    metrics: dict[str, Any] = field(default_factory=dict)  # final training metrics, wall-time hours, ...
    config: dict[str, Any] = field(default_factory=dict)  # the full training config
    code_version: str = ""  # git commit of the code that wrote it
    created: float = 0.0  # unix time
    format_version: int = FORMAT_VERSION

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str, *, path: str | Path) -> CheckpointHeader:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise CheckpointError(path, f"header is not valid JSON ({exc})") from exc
        if not isinstance(data, dict):
            raise CheckpointError(path, "header is not a JSON object")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise CheckpointError(path, f"header has unknown fields {sorted(unknown)}")
        try:
            header = cls(**data)
        except TypeError as exc:
            raise CheckpointError(path, f"header is incomplete ({exc})") from exc
        if header.format_version != FORMAT_VERSION:
            raise CheckpointError(path, f"format version {header.format_version}, this code reads {FORMAT_VERSION}")
        return header


def code_version() -> str:
    """The git commit of this checkout ('' outside git), recorded in every checkpoint."""
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                             cwd=Path(__file__).parent, timeout=5, check=False)
        return out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def save_checkpoint(path: str | Path, *, tensors: dict[str, torch.Tensor], header: CheckpointHeader) -> Path:
    """Write weights and header atomically (a crash never leaves a half-written checkpoint)."""
    from safetensors.torch import save_file

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not header.created:
        header = dataclasses.replace(header, created=time.time())
    if not header.code_version:
        header = dataclasses.replace(header, code_version=code_version())
    tmp = path.with_name(path.name + ".tmp")
    contiguous = {k: v.detach().contiguous().cpu() for k, v in tensors.items()}
    save_file(contiguous, str(tmp), metadata={HEADER_KEY: header.to_json()})
    os.replace(tmp, path)
    return path


def read_header(path: str | Path) -> CheckpointHeader:
    """The header alone (cheap: the weights are not read)."""
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise CheckpointError(path, "no such file")
    try:
        with safe_open(str(path), framework="pt") as f:
            metadata = f.metadata() or {}
    except Exception as exc:  # safetensors raises its own error types for truncated or foreign files
        raise CheckpointError(path, f"not a readable safetensors file ({exc})") from exc
    if HEADER_KEY not in metadata:
        raise CheckpointError(path, f"safetensors file without the {HEADER_KEY!r} header: not a checkpoint of ours")
    header = CheckpointHeader.from_json(metadata[HEADER_KEY], path=path)
    if header.encoding not in KNOWN_ENCODINGS:
        raise CheckpointError(path, f"observation encoding {header.encoding!r} is not one this code produces "
                                    f"({', '.join(KNOWN_ENCODINGS)})")
    return header


def load_checkpoint(path: str | Path) -> tuple[CheckpointHeader, dict[str, torch.Tensor]]:
    """Header and weights, with every failure reported as a CheckpointError naming the file."""
    from safetensors.torch import load_file

    header = read_header(path)
    try:
        tensors = load_file(str(path))
    except Exception as exc:
        raise CheckpointError(path, f"weights are truncated or corrupt ({exc})") from exc
    return header, tensors


def load_policy(path: str | Path, *, layout: str | None = None) -> Policy:
    """A playing policy from a checkpoint; ``layout`` (if given) must be the one it was trained on."""
    header, tensors = load_checkpoint(path)
    if layout is not None and header.layout != layout:
        raise CheckpointError(path, f"trained on layout {header.layout!r}, not {layout!r}")
    target = POLICY_LOADERS.get(header.algorithm)
    if target is None:
        raise CheckpointError(path, f"unknown algorithm {header.algorithm!r}; known: {', '.join(POLICY_LOADERS)}")
    module_name, func_name = target.split(":")
    loader = getattr(importlib.import_module(module_name), func_name)
    try:
        return loader(header, tensors, path=Path(path))
    except CheckpointError:
        raise
    except (KeyError, RuntimeError, ValueError) as exc:  # missing or mis-shaped tensors
        raise CheckpointError(path, f"weights do not match the header's network ({exc})") from exc


MANIFEST_NAME = "manifest.json"
"""The file that lists the agents shipped to a folder (name, file, steps, finished, sha256, ...)."""


def manifest_entries(directory: Path) -> dict[str, dict[str, Any]]:
    """The manifest entries of the agents shipped to ``directory``, by name (none if it has no manifest)."""
    manifest = Path(directory) / MANIFEST_NAME
    return {e["name"]: e for e in json.loads(manifest.read_text())["models"]} if manifest.is_file() else {}


def file_sha256(path: str | Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()
