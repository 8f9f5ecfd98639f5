"""PBT (population-based training, as the human_aware_rl baseline of Carroll et al. 2019) on the batched engine.

A population of ``population`` PPO agents is trained together; in every environment one member is
trained on its seat and the other seat is played by a member drawn uniformly from the population
(itself included) at every episode start, so each agent learns to play with the others. Every
``interval`` updates the member with the lowest fitness (mean sparse return of its last
``fitness_window`` episodes) is replaced by the member with the highest: weights and optimiser
state are copied, and each of its PPO hyperparameters (lr, ent_coef, clip, gae_lambda, vf_coef) is
multiplied with probability ``mutate_prob`` by a factor drawn from ``mutation_factors``
(human_aware_rl: 0.75 or 1.25, probability 0.33; GAE lambda is mutated as 1 - lambda so it stays
below 1). The batch size is not mutated (all members share one engine batch).

Run folder: ``config.json``, ``metrics.csv`` (the population's updates), ``members/`` (each member's
latest weights), ``resume.pt``, and ``final.safetensors``, the fittest member, when complete.
"""

from __future__ import annotations

import argparse
import copy
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from agents.baselines import (
    FINAL_FILE,
    MUTABLE_HYPERS,
    BaselineConfig,
    RunResult,
    add_config_arguments,
    run_train_command,
    write_plain_checkpoint,
)
from agents.population_loop import Population, train_population
from agents.run_folder import open_run

MEMBERS_DIR = "members"
PBT_METRICS = ("pbt/replaced", "pbt/source", "pbt/worst_fitness", "pbt/best_fitness")


@dataclass(frozen=True)
class PBTConfig(BaselineConfig):
    """PBT's settings (PPO ones as E3T's, each member's own copy mutated). The run costs about
    ``population`` self-play runs of ``total_steps``: with the defaults (5 members, 5e6 steps each)
    about 2.3 CPU hours on cramped_room with one torch thread here (about 3,000 member-steps per CPU
    second, ``python -m agents bench methods``)."""

    algorithm: str = "pbt"
    """Recorded in checkpoints."""
    population: int = 5
    """Members trained together."""
    interval: int = 10
    """Updates between two replace-worst-by-mutated-best steps."""
    fitness_window: int = 60
    """Episodes of each member averaged into its fitness."""
    mutate_prob: float = 0.33
    """Probability that each hyperparameter of the copied member is mutated (human_aware_rl: 0.33)."""
    mutation_factors: str = "0.75,1.25"
    """Comma-separated factors a mutated hyperparameter is multiplied by, one drawn at random."""


def fitness(pop: Population, window: int) -> np.ndarray:
    """Mean sparse return of each member's last ``window`` episodes (-inf for a member without any)."""
    return np.array([float(np.mean(r[-window:])) if r else -math.inf for r in pop.recent_returns])


def mutate(hypers: dict[str, float], *, factors: tuple[float, ...], prob: float,
           generator: torch.Generator) -> dict[str, float]:
    """A copy of ``hypers`` with each entry multiplied, with probability ``prob``, by one of ``factors``."""
    new = dict(hypers)
    for name in MUTABLE_HYPERS:
        if float(torch.rand((), generator=generator)) >= prob:
            continue
        factor = factors[int(torch.randint(len(factors), (), generator=generator))]
        if name == "gae_lambda":
            new[name] = 1.0 - (1.0 - hypers[name]) * factor
        elif name == "clip":
            new[name] = min(hypers[name] * factor, 0.5)
        else:
            new[name] = hypers[name] * factor
    return new


def replace_worst(pop: Population, *, window: int, factors: tuple[float, ...], prob: float,
                  generator: torch.Generator) -> dict[str, float]:
    """PBT's exploit/explore step, in place: the least fit member becomes a mutated copy of the fittest.

    Nothing changes when every member is equally fit. The copy also inherits the fittest member's
    episode returns, so it is not judged on the history of the weights it replaced.
    """
    fit = fitness(pop, window)
    worst, best = int(np.argmin(fit)), int(np.argmax(fit))
    if not fit[best] > fit[worst]:
        return {"pbt/replaced": -1.0, "pbt/source": -1.0, "pbt/worst_fitness": float(fit[worst]),
                "pbt/best_fitness": float(fit[best])}
    pop.nets[worst].load_state_dict(pop.nets[best].state_dict())
    pop.optimizers[worst].load_state_dict(copy.deepcopy(pop.optimizers[best].state_dict()))
    pop.hypers[worst] = mutate(pop.hypers[best], factors=factors, prob=prob, generator=generator)
    pop.recent_returns[worst] = list(pop.recent_returns[best])
    return {"pbt/replaced": float(worst), "pbt/source": float(best), "pbt/worst_fitness": float(fit[worst]),
            "pbt/best_fitness": float(fit[best])}


def train(config: PBTConfig, *, out: Path | str, resume: bool = False, progress: bool = True,
          max_updates: int | None = None) -> RunResult:
    """Train (or resume) the population into ``out``; ``final.safetensors`` is the fittest member."""
    out = Path(out)
    config, saved = open_run(config, out, resume)
    factors = tuple(float(f) for f in config.mutation_factors.split(",") if f.strip())

    def after_update(pop: Population, update: int, generator: torch.Generator) -> dict[str, float]:
        for returns in pop.recent_returns:  # only the fitness window is ever read
            del returns[:-config.fitness_window]
        if update % config.interval == 0 and update < config.num_updates:
            return replace_worst(pop, window=config.fitness_window, factors=factors, prob=config.mutate_prob,
                                 generator=generator)
        return dict.fromkeys(PBT_METRICS, math.nan)

    result = train_population(config, out=out, population=config.population, partner_mode="population",
                              saved=saved, progress=progress, max_updates=max_updates, after_update=after_update,
                              metrics_file="metrics.csv")
    if result.done and not result.history and (out / FINAL_FILE).is_file():  # resumed a finished run
        return RunResult(checkpoint=out / FINAL_FILE, metrics={}, histories={"population": []}, done=True)
    pop = result.population
    last = result.history[-1] if result.history else {}
    steps = int(last.get("step", 0))
    for k, net in enumerate(pop.nets):
        hypers = {f"hyper/{n}": v for n, v in pop.hypers[k].items()}
        write_plain_checkpoint(out / MEMBERS_DIR / f"member{k}.safetensors", config=config, net=net, steps=steps,
                               metrics={**last, "member": float(k), **hypers})
    if not result.done:
        return RunResult(checkpoint=None, metrics=last, histories={"population": result.history}, done=False)
    best = int(np.argmax(fitness(pop, config.fitness_window)))
    final = write_plain_checkpoint(out / FINAL_FILE, config=config, net=pop.nets[best], steps=steps, metrics={
        **last, "member": float(best), "wall_hours": result.wall_s / 3600.0,
        **{f"hyper/{n}": v for n, v in pop.hypers[best].items()}})
    return RunResult(checkpoint=final, metrics=last, histories={"population": result.history}, done=True)


def add_train_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser, PBTConfig)


def run_train(args: argparse.Namespace) -> int:
    return run_train_command(PBTConfig, train, args)
