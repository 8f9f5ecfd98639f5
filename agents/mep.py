"""MEP (Maximum Entropy Population-based training, Zhao et al. 2023), two stages, on the batched engine.

Stage 1 trains a population of ``population`` self-play PPO agents together; each member's reward
gets the population-entropy bonus ``entropy_coef * -log(mean over members of pi_k(a_t | s_t))`` for
the action it took (``agents.population.population_entropy_bonus``), which pushes the members
apart and the population's mean policy towards high entropy. Snapshots of every member are kept
at ``snapshot_fractions`` of its training.

Stage 2 trains one ego agent with PPO against those snapshots (the members and their earlier
checkpoints), each environment's partner fixed for an episode and drawn with MEP's prioritised
sampling: probability proportional to rank(1 / mean return with that partner)^alpha
(``agents.population.prioritized_probs``), so the partners the ego does worst with come up most.

Run folder: ``config.json``, ``population_metrics.csv`` and ``pool/`` (stage 1), ``metrics.csv``,
``checkpoint.safetensors`` and ``final.safetensors`` (the ego, stage 2), ``resume.pt`` (either
stage, ``--resume`` continues where it stopped). ``total_steps`` is each member's budget and
``ego_steps`` the ego's (by default the same), so the run costs about ``population`` self-play runs
of ``total_steps`` plus one of ``ego_steps``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tarfile
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, fields
from functools import partial
from pathlib import Path
from typing import Any, ClassVar

from agents.baselines import (
    BaselineConfig,
    RunResult,
    add_config_arguments,
    load_plain_net,
    run_train_command,
)
from agents.checkpoint import read_header
from agents.partner_pool import train_against_pool
from agents.population_loop import (
    POOL_DIR,
    restore_initial_snapshots,
    snapshot_path,
    snapshot_updates,
    train_population,
)
from agents.population_loop import STAGE as POPULATION_STAGE
from agents.run_folder import CONFIG_FILE, RESUMABLE_SETTINGS, RunFolderError, open_run, saved_settings

POPULATION_FILE = "population.json"
"""Written when stage 1 is complete: its wall time and the snapshot files of the pool."""
STAGE1_FILES = (POPULATION_FILE, "population_metrics.csv")
STAGE2_SETTINGS = ("alpha", "return_window", "pool_initial_weights", "pool_min_return", "ego_steps", "ego_seed",
                   "ego_shaping_horizon", "ego_shaping_hold")
"""What a run started from another run's stage 1 may set differently (with the machine settings)."""


@dataclass(frozen=True)
class MEPConfig(BaselineConfig):
    """MEP's settings; the PPO ones are E3T's except lr and minibatches, which follow the public MEP code.

    The defaults (population 5 as the public code, 5e6 steps per policy as E3T) fit this 2-core
    machine in memory and in about 3.3 CPU hours on cramped_room with one torch thread: stage 1
    measured about 2,700 member-steps per CPU second, stage 2 about 2,000 steps per CPU second
    (``python -m agents bench methods``); shared with other jobs, expect about 4 hours or more.
    ``--population 3 --steps 1e6`` is a 30-minute run.
    """

    RESUMABLE: ClassVar[tuple[str, ...]] = (*RESUMABLE_SETTINGS, "ego_steps")
    """A resume may also change the ego's length (to train a finished ego on, from its own state)."""

    algorithm: str = "mep"
    """Recorded in checkpoints."""
    lr: float = 8e-4
    """Adam learning rate (public MEP code)."""
    minibatches: int = 10
    """PPO minibatches per epoch (public MEP code)."""
    population: int = 5
    """Stage 1: members of the population (public MEP code: 5)."""
    entropy_coef: float = 0.01
    """Stage 1: weight lambda of the population-entropy bonus (public MEP code: 0.01)."""
    snapshot_fractions: str = "0,0.33,0.67,1"
    """Stage 1: fractions of training at which each member is saved into the pool (0 = the initial weights).

    The initial weights are in by default (as the init/mid/final pools of the public MEP and HSP
    code): without an unskilled partner the ego learns to leave the serving to its partner. On
    asymmetric_advantages, 0.33,0.67,1 gave an ego that never served from seat 0; with 0
    added it served there and scored 119.2 against 97.8 with H_proxy (docs/results/mep_pool_initial_weights.md).
    ``pool_initial_weights`` leaves them out of stage 2 where a layout needs it."""
    alpha: float = 3.0
    """Stage 2: exponent of the rank-based prioritised sampling (public MEP code: 3; 0 = uniform)."""
    return_window: int = 20
    """Stage 2: episodes per partner averaged into the return the sampling ranks by."""
    pool_initial_weights: bool = True
    """Stage 2: put the members' initial weights (the snapshots at 0) into the ego's pool.

    Off on forced_coordination, where neither player can score alone: there an unskilled partner
    scores 0 whatever the ego does, and prioritised sampling gave the five of them most of the
    ego's games, so its training return stayed near 5 for 1e7 steps. Without them it rose from
    the start (docs/results/mep_pool_initial_weights.md). Stage 1 saves the snapshots either way."""
    pool_min_return: float = 0.0
    """Stage 2: leave out the trained snapshots whose member returned less than this in self-play when
    it was saved (sparse reward per game, from the snapshot's header); ``pool_initial_weights``
    alone decides on the initial weights.

    0 keeps every snapshot, as MEP does. A member that never learned to play (1 of 5 on
    forced_coordination and on counter_circuit, within 5e6 steps) leaves three snapshots that do
    nothing; tied at the bottom, they get most of prioritised sampling's draws. Leaving them out
    (``--pool-min-return 10``, half a soup a game) raised the forced_coordination ego from 17.5 to
    24.8 with H_proxy (docs/results/mep_pool_initial_weights.md)."""
    ego_steps: int = 0
    """Stage 2: environment steps of the ego (0 = ``total_steps``, as each member's).

    The ego learns from a pool of many partners and needs more steps than a member: on
    coordination_ring its score with H_proxy went from 59.2 at 5e6 to 78.0 at 1e7
    (docs/results/mep_ego_steps.md), and the shipped sweep gives it 1e7."""

    ego_seed: int = -1
    """Stage 2: the ego's seed (-1 = ``seed``, the population's).

    With ``--stage1-from`` it trains other egos on one finished population, which tells an ego that
    failed by chance from a pool it cannot learn with (docs/results/mep_ego_collapse.md)."""
    ego_shaping_horizon: int = -1
    """Stage 2: steps over which the ego's shaped reward is annealed to 0 (-1 = ``shaping_horizon``).

    coordination_ring seed 1's shipped ego had not yet scored with its hardest partner when its
    shaping ended at 2.5e6 steps, and never did (docs/results/mep_ego_collapse.md)."""
    ego_shaping_hold: float = -1.0
    """Stage 2: the shaping weight at which the anneal pauses while any pool partner is scoreless, up
    to the ego's halfway point (-1 = no pause).

    A later end of shaping for every ego rescued a stalled coordination_ring ego but slowed a healthy
    one by 4-5M steps (docs/results/mep_ego_collapse.md); this keys the end to the stall's sign. At 0.2
    it did not rescue that ego (step 4 there), so no plan sets it."""

    @property
    def stage2_steps(self) -> int:
        return self.ego_steps or self.total_steps

    @property
    def stage2_seed(self) -> int:
        return self.seed if self.ego_seed < 0 else self.ego_seed

    @property
    def stage2_shaping_hold(self) -> float | None:
        return None if self.ego_shaping_hold < 0 else self.ego_shaping_hold

    @property
    def stage2_shaping_horizon(self) -> int:
        return self.shaping_horizon if self.ego_shaping_horizon < 0 else self.ego_shaping_horizon


def pool_paths(out: Path) -> list[Path]:
    """The snapshot files stage 1 left in the run folder, in the order it wrote them."""
    info = json.loads((out / POPULATION_FILE).read_text())
    return [out / p for p in info["snapshots"]]


def snapshot_return(path: Path) -> float:
    """The self-play sparse return the snapshot's member had in the update it was saved after (0 for
    an update that finished no game)."""
    metrics = read_header(path).metrics
    member = metrics.get("member")
    value = metrics.get(f"member{int(member)}/sparse_return") if member is not None else None
    return 0.0 if value is None else float(value)


def ego_pool(out: Path, config: MEPConfig) -> list[Path]:
    """The partners stage 2 trains against: stage 1's snapshots, less the initial weights unless asked
    for, less those below ``pool_min_return``."""
    paths = pool_paths(out)
    initial = {snapshot_path(out, k, 0) for k in range(config.population)}
    trained = [p for p in paths if p not in initial]
    if config.pool_min_return > 0:
        trained = [p for p in trained if snapshot_return(p) >= config.pool_min_return]
        if not trained:
            raise ValueError(f"no trained snapshot in {out / 'pool'} returned {config.pool_min_return:g} or more "
                             f"in self-play; lower --pool-min-return")
    keep = {*trained, *(initial if config.pool_initial_weights else ())}
    return [p for p in paths if p in keep]


def train_population_stage(config: BaselineConfig, *, out: Path, population: int, entropy_coef: float,
                           snapshot_fractions: str, saved: dict[str, Any] | None, progress: bool,
                           max_updates: int | None) -> tuple[bool, list[dict[str, float]]]:
    """Stage 1 (shared with FCP, which runs it without the bonus); writes ``population.json`` when complete."""
    result = train_population(config, out=out, population=population, entropy_coef=entropy_coef,
                              partner_mode="self",
                              snapshots_at=snapshot_updates(snapshot_fractions, config.num_updates),
                              saved=saved, progress=progress, max_updates=max_updates)
    if result.done:
        (out / POPULATION_FILE).write_text(json.dumps({
            "wall_s": result.wall_s, "snapshots": [str(p.relative_to(out)) for p in result.snapshots]}, indent=2))
    return result.done, result.history


def refuse_a_new_length_for_an_unfinished_stage1(out: Path, config: BaselineConfig, *, resume: bool) -> None:
    """Stage 1 places its snapshots at ``--snapshot-fractions`` of its planned length: a resume that changed
    ``total_steps`` before stage 1 finished would add snapshots at the new places beside the old ones
    (and a different pool for the ego), so it is refused. Once stage 1 is done the length is free."""
    if not resume or (out / POPULATION_FILE).is_file():
        return
    planned = saved_settings(out, type(config)).get("total_steps")
    if planned is not None and planned != config.total_steps:
        raise RunFolderError(f"{out}: stage 1 is unfinished and places its snapshots for --total-steps {planned}; "
                             f"resume it with that length (it may change once stage 1 is done)")


@contextmanager
def stage1_source(path: Path) -> Iterator[Path]:
    """The run folder ``--stage1-from`` names: the folder itself, or the one run folder inside a run_state
    archive (``agents/checkpoints/run_state/*.tar.gz``), unpacked into a temporary folder for the copy."""
    if path.is_dir():
        yield path
        return
    if not path.is_file():
        raise RunFolderError(f"--stage1-from {path}: no such run folder or run archive")
    with tempfile.TemporaryDirectory(prefix="stage1-") as tmp:
        try:
            with tarfile.open(path) as archive:
                archive.extractall(tmp, filter="data")
        except (tarfile.TarError, OSError, EOFError) as exc:
            raise RunFolderError(f"{path}: cannot unpack the run archive ({exc})") from exc
        folders = [p for p in Path(tmp).iterdir() if p.is_dir()]
        if len(folders) != 1:
            raise RunFolderError(f"{path}: a run archive holds one run folder, this one holds {len(folders)}")
        yield folders[0]


def check_stage1_source(source: Path, config: MEPConfig) -> None:
    """Refuse a ``--stage1-from`` run whose stage 1 is unfinished or was trained with other settings."""
    if not (source / POPULATION_FILE).is_file():
        raise RunFolderError(f"{source} has no finished stage 1 (no {POPULATION_FILE})")
    theirs = MEPConfig(**json.loads((source / CONFIG_FILE).read_text()))
    free = {*STAGE2_SETTINGS, *RESUMABLE_SETTINGS} - {"total_steps"}  # total_steps is each member's length
    differs = [f"{f.name} {getattr(theirs, f.name)!r} (this run: {getattr(config, f.name)!r})"
               for f in fields(config) if f.name not in free
               and getattr(theirs, f.name) != getattr(config, f.name)]
    if differs:
        raise RunFolderError(f"{source}'s stage 1 was trained with other settings: {', '.join(differs)}")


def train(config: MEPConfig, *, out: Path | str, resume: bool = False, progress: bool = True,
          max_updates: int | None = None, stage1_from: Path | None = None) -> RunResult:
    """Train (or resume) both stages into ``out``; ``max_updates`` stops after that many updates in
    this call (population updates count once each), leaving a resumable run.

    ``stage1_from`` starts a new run from another run's finished stage 1 (its pool, population
    file and curves are copied; a run folder or a run_state archive of one), to train an ego with
    other stage-2 settings without the hours of stage 1 again; every stage-1 setting must be the same.
    """
    out = Path(out)
    with stage1_source(Path(stage1_from)) if stage1_from is not None and not resume else nullcontext() as source:
        if source is not None:
            check_stage1_source(source, config)
        refuse_a_new_length_for_an_unfinished_stage1(out, config, resume=resume)
        config, saved = open_run(config, out, resume)
        if source is not None:
            shutil.copytree(source / POOL_DIR, out / POOL_DIR)
            for name in STAGE1_FILES:
                shutil.copy2(source / name, out / name)
    histories: dict[str, list[dict[str, float]]] = {"population": [], "ego": []}
    copied = saved is None and (out / POPULATION_FILE).is_file()  # stage 1 from another run
    if not copied and (saved is None or saved["stage"] == POPULATION_STAGE):
        done, histories["population"] = train_population_stage(
            config, out=out, population=config.population, entropy_coef=config.entropy_coef,
            snapshot_fractions=config.snapshot_fractions, saved=saved, progress=progress, max_updates=max_updates)
        if not done:
            return RunResult(checkpoint=None, metrics=histories["population"][-1] if histories["population"] else {},
                             histories=histories, done=False)
        saved = None
        if max_updates is not None:
            max_updates -= len(histories["population"])
            if max_updates <= 0:
                return RunResult(checkpoint=None, metrics=histories["population"][-1], histories=histories, done=False)
    earlier = json.loads((out / POPULATION_FILE).read_text())["wall_s"]
    restore_initial_snapshots(out, config, pool_paths(out), config.population)  # archives leave them out
    pool = ego_pool(out, config)
    partners = [load_plain_net(p, layout=config.layout) for p in pool]
    result = train_against_pool(config, out=out, partners=partners, total_steps=config.stage2_steps,
                                alpha=config.alpha, return_window=config.return_window, saved=saved,
                                progress=progress, max_updates=max_updates, earlier_wall_s=earlier,
                                partner_names=[p.stem for p in pool], seed=config.stage2_seed,
                                shaping_horizon=config.stage2_shaping_horizon,
                                shaping_hold=config.stage2_shaping_hold)
    histories["ego"] = result.history
    return RunResult(checkpoint=result.checkpoint, metrics=result.metrics, histories=histories, done=result.done)


def add_train_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser, MEPConfig)
    parser.add_argument("--stage1-from", type=Path, default=None, metavar="RUN",
                        help="start from RUN's finished stage 1 (copied; its stage-1 settings must be these) and "
                             "train only the ego, e.g. with other --pool-* settings; RUN is a run folder or an "
                             "archive of one (agents/checkpoints/run_state/*.tar.gz); ignored with --resume")


def run_train(args: argparse.Namespace) -> int:
    return run_train_command(MEPConfig, partial(train, stage1_from=args.stage1_from), args)
