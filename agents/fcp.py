"""FCP (Fictitious Co-Play, Strouse et al. 2021) on the batched engine.

Stage 1 trains ``population`` independent self-play seeds (MEP's stage 1 without the entropy
bonus: each member only ever plays with itself) and keeps each seed's initial, middle and final
weights (``snapshot_fractions``), so the pool holds partners of every skill level. Stage 2 trains
a best response against that pool, each environment's partner drawn uniformly at every episode
start (``alpha`` = 0; a positive alpha gives MEP's prioritised sampling instead).

``--partners`` skips stage 1 and uses existing checkpoints instead: comma-separated
``.safetensors`` files or run folders (a folder gives its ``final.safetensors`` and any
``pool/*.safetensors``). ``train sp`` runs keep only their latest and final weights, so a pool
built from them has no past checkpoints unless their files are listed.

Run folder: as MEP's (``population_metrics.csv``, ``pool/``, ``metrics.csv``,
``checkpoint.safetensors``, ``final.safetensors``, ``resume.pt``).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

from agents.baselines import (
    FINAL_FILE,
    BaselineConfig,
    RunResult,
    add_config_arguments,
    load_plain_net,
    run_train_command,
)
from agents.mep import (
    POPULATION_FILE,
    pool_paths,
    refuse_a_new_length_for_an_unfinished_stage1,
    train_population_stage,
)
from agents.partner_pool import train_against_pool
from agents.population_loop import POOL_DIR
from agents.population_loop import STAGE as POPULATION_STAGE
from agents.run_folder import open_run


@dataclass(frozen=True)
class FCPConfig(BaselineConfig):
    """FCP's settings (PPO ones as E3T's). The run costs about (population + 1) self-play runs of
    ``total_steps``: with the defaults (5 seeds, 5e6 steps per policy) about 3.2 CPU hours on
    cramped_room with one torch thread here (``python -m agents bench methods``: about 3,000 steps
    per CPU second for the seeds, 1,700-2,000 for the best response against 15 partners)."""

    algorithm: str = "fcp"
    """Recorded in checkpoints."""
    population: int = 5
    """Stage 1: self-play seeds trained for the pool."""
    snapshot_fractions: str = "0,0.5,1"
    """Stage 1: fractions of each seed's training saved into the pool (FCP: initial, middle, final)."""
    partners: str = ""
    """Comma-separated checkpoints or run folders to use as the pool instead of training stage 1."""
    alpha: float = 0.0
    """Stage 2: exponent of rank-based prioritised sampling of partners (FCP: 0, uniform)."""
    return_window: int = 20
    """Stage 2: episodes per partner averaged into the return the sampling ranks by (logged when alpha = 0)."""


def given_partner_paths(spec: str) -> list[Path]:
    """The checkpoint files named by ``--partners``."""
    paths: list[Path] = []
    for part in spec.split(","):
        if not part.strip():
            continue
        path = Path(part.strip())
        if path.is_dir():
            found = sorted((path / POOL_DIR).glob("*.safetensors")) if (path / POOL_DIR).is_dir() else []
            if (path / FINAL_FILE).is_file():
                found.append(path / FINAL_FILE)
            if not found:
                raise FileNotFoundError(f"{path} holds no {FINAL_FILE} and no {POOL_DIR}/*.safetensors")
            paths += found
        elif path.is_file():
            paths.append(path)
        else:
            raise FileNotFoundError(f"partner checkpoint {path} does not exist")
    return paths


def train(config: FCPConfig, *, out: Path | str, resume: bool = False, progress: bool = True,
          max_updates: int | None = None) -> RunResult:
    """Train (or resume) the partner seeds, then the best response, into ``out``."""
    out = Path(out)
    if not config.partners:
        refuse_a_new_length_for_an_unfinished_stage1(out, config, resume=resume)
    config, saved = open_run(config, out, resume)
    histories: dict[str, list[dict[str, float]]] = {"population": [], "ego": []}
    if config.partners:
        partner_files, earlier = given_partner_paths(config.partners), 0.0
    else:
        if saved is None or saved["stage"] == POPULATION_STAGE:
            done, histories["population"] = train_population_stage(
                config, out=out, population=config.population, entropy_coef=0.0,
                snapshot_fractions=config.snapshot_fractions, saved=saved, progress=progress, max_updates=max_updates)
            last = histories["population"][-1] if histories["population"] else {}
            if not done:
                return RunResult(checkpoint=None, metrics=last, histories=histories, done=False)
            saved = None
            if max_updates is not None:
                max_updates -= len(histories["population"])
                if max_updates <= 0:
                    return RunResult(checkpoint=None, metrics=last, histories=histories, done=False)
        partner_files = pool_paths(out)
        earlier = json.loads((out / POPULATION_FILE).read_text())["wall_s"]
    partners = [load_plain_net(p, layout=config.layout) for p in partner_files]
    result = train_against_pool(config, out=out, partners=partners, alpha=config.alpha,
                                return_window=config.return_window, saved=saved, progress=progress,
                                max_updates=max_updates, earlier_wall_s=earlier,
                                partner_names=[str(p) for p in partner_files])
    histories["ego"] = result.history
    return RunResult(checkpoint=result.checkpoint, metrics=result.metrics, histories=histories, done=result.done)


def add_train_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser, FCPConfig)


def run_train(args: argparse.Namespace) -> int:
    return run_train_command(FCPConfig, train, args)
