"""A training run's folder: starting it, resuming it, and which settings a resume may change.

Every training entry point (``train e3t|sp|mep|fcp|pbt``) writes ``config.json`` when it starts and
``resume.pt`` as it goes. A resumed run keeps its saved config, except for the settings its config
class lists in ``RESUMABLE`` (its length and the machine settings): those come from the command
line, and an option the command line leaves out keeps the run's saved value.
"""

from __future__ import annotations

import dataclasses
import json
import warnings
from pathlib import Path
from typing import Any, TypeVar

import torch

from agents.atomic_file import atomic_write
from agents.networks import check_precision
from agents.overcooked.layouts import Layout, load_layout, parse_grid

RESUME_FILE = "resume.pt"
CONFIG_FILE = "config.json"
RESUMABLE_SETTINGS = ("total_steps", "threads", "precision", "checkpoint_minutes")
"""What every resumed run may change: its length and the machine settings. The rest of its config is kept."""

C = TypeVar("C")


class RunFolderError(RuntimeError):
    """The run folder cannot be used as asked (exists without --resume, or has nothing to resume)."""


class RunConfigError(ValueError):
    """The run's settings cannot be used (an unknown layout, a precision not offered). Raised before a fresh
    run's folder is made, so that the corrected command is not refused for a folder the typo left."""


def run_layout(config: Any) -> Layout:
    """The layout a training config names: its inline ``layout_grid`` if it has one, else ``layout``."""
    if config.layout_grid:
        return parse_grid(config.layout_grid.split("/"), name=config.layout)
    return load_layout(config.layout)


def resumable(cls: type) -> tuple[str, ...]:
    """The settings a resumed run of config class ``cls`` may change (``cls.RESUMABLE``, else the common ones)."""
    return tuple(getattr(cls, "RESUMABLE", RESUMABLE_SETTINGS))


def saved_settings(out: Path, cls: type) -> dict[str, Any]:
    """Every setting of ``cls`` saved in the run in ``out`` (empty if it has no config.json).

    The command line starts a ``--resume`` from these, so an option left out keeps the run's value (its
    layout, its precision, its length) instead of falling back to the default, and ``open_run`` warns
    only about options that were given and cannot change.
    """
    path = Path(out) / CONFIG_FILE
    if not path.is_file():
        return {}
    saved = json.loads(path.read_text())
    return {f.name: saved[f.name] for f in dataclasses.fields(cls) if f.name in saved}


def open_run(config: C, out: Path, resume: bool) -> tuple[C, dict[str, Any] | None]:
    """The config to run with and the saved training state (None for a fresh run).

    A fresh run refuses a folder that holds anything; a resume needs ``resume.pt`` and warns about
    every setting it ignores because the run's saved value stands.
    """
    assert dataclasses.is_dataclass(config) and not isinstance(config, type)
    try:
        check_precision(config.precision)  # type: ignore[attr-defined]
        if not resume:  # a resume trains on its saved layout
            run_layout(config)
    except ValueError as exc:
        raise RunConfigError(str(exc)) from exc
    cls = type(config)
    if not resume:
        if out.exists() and any(out.iterdir()):
            raise RunFolderError(f"{out} already exists; pass --resume to continue it or choose another --out")
        out.mkdir(parents=True, exist_ok=True)
        _save_config(out, config)
        return config, None
    if not (out / RESUME_FILE).is_file():
        raise RunFolderError(f"{out} has no {RESUME_FILE} to resume from")
    saved_config = cls(**json.loads((out / CONFIG_FILE).read_text()))
    changeable = resumable(cls)
    differs = [f.name for f in dataclasses.fields(config)
               if f.name not in changeable and getattr(saved_config, f.name) != getattr(config, f.name)]
    if differs:
        warnings.warn(f"resuming {out} with its saved config; ignoring the new values of {differs}", stacklevel=3)
    config = dataclasses.replace(saved_config, **{k: getattr(config, k) for k in changeable})
    _save_config(out, config)
    return config, torch.load(out / RESUME_FILE, weights_only=True)


def _save_config(out: Path, config: Any) -> None:
    """Write ``config.json`` atomically: a resume rewrites it, and a half-written one would strand ``resume.pt``."""
    with atomic_write(out / CONFIG_FILE) as tmp:
        tmp.write_text(json.dumps(dataclasses.asdict(config), indent=2))


def save_resume(out: Path, payload: dict[str, Any]) -> None:
    """Write ``resume.pt`` atomically: a kill mid-write leaves the previous one intact."""
    with atomic_write(out / RESUME_FILE) as tmp:
        torch.save(payload, tmp)
