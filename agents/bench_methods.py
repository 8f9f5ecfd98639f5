"""``python -m agents bench methods``: whole-loop training throughput of every method and projected wall times.

Each method runs a few PPO updates with the same settings (layout, environments per policy, rollout
length, epochs, minibatches, network, threads); the first update of each stage is a warm-up and is
not timed. Throughput is environment steps per second of the whole loop (rollout, GAE, PPO update,
logging), by wall clock and by this process's CPU time (on a machine shared with other jobs the
CPU-time figure is what an idle core would give). The projection is for the same budget of
environment steps per trained policy:

- SP, E3T: ``budget / rate``;
- MEP: ``population * budget / rate(stage 1) + ego_budget / rate(stage 2)`` (``ego_budget`` defaults to
  ``budget``, the equal budget Table 2 compares at; the shipped plan gives MEP's ego 1e7);
- FCP: ``population * budget / rate(self-play seeds) + budget / rate(best response)``;
- PBT: ``population * budget / rate``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path
from typing import Any

from agents.baselines import BaselineConfig, RunResult
from agents.networks import PRECISIONS

METHODS = ("sp", "e3t", "mep", "fcp", "pbt")


@dataclass(frozen=True)
class StageRate:
    method: str
    stage: str
    steps_per_s: float
    """Environment steps per wall-clock second of the whole loop (all members' steps for a population)."""
    steps_per_cpu_s: float
    """Environment steps per CPU second of this process (what an idle core would give; robust to a shared machine)."""
    policies: int
    """Policies trained with ``budget`` steps each in this stage."""
    budget: float | None = None
    """Env steps per policy in this stage when it has its own (MEP's ego), else the projection's budget."""

    def hours(self, budget: float, *, cpu: bool = False) -> float:
        steps = budget if self.budget is None else self.budget
        return self.policies * steps / (self.steps_per_cpu_s if cpu else self.steps_per_s) / 3600.0


def machine_description() -> str:
    """The CPU model and core count, e.g. 'AMD EPYC, 2 cores': rates are only comparable on one machine,
    and the same cloud machine type has come with CPUs 3x apart in speed."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:  # not Linux
        pass
    return f"{model}, {os.cpu_count()} cores"


def _timed(call: Callable[[], Any]) -> tuple[Any, float]:
    """The call's result and the share of a CPU this process got while it ran (CPU seconds / wall seconds)."""
    wall, cpu = time.perf_counter(), time.process_time()
    result = call()
    return result, (time.process_time() - cpu) / (time.perf_counter() - wall)


def bench_methods(*, layout: str = "cramped_room", updates: int = 2, threads: int = 1, num_envs: int = 30,
                  num_steps: int = 400, epochs: int = 8, minibatches: int = 6, population: int = 5,
                  budget: float = 5e6, ego_budget: float | None = None, methods: Sequence[str] = METHODS,
                  precision: str = "float32") -> list[StageRate]:
    """Time ``updates`` updates (after one warm-up update) of each stage of each method and print the table.

    Each stage runs one update, stops, and is resumed for the timed updates, so the warm-up (first
    calls into torch and numba, allocator growth) is left out. Rates come from the loop's own timing
    of each update (``time/update``); the resumed call's CPU seconds per wall second convert them to
    CPU-time rates.
    """
    from agents import e3t, fcp, mep, pbt

    unknown = set(methods) - set(METHODS)
    if unknown:
        raise ValueError(f"unknown methods {sorted(unknown)}; known: {', '.join(METHODS)}")
    common: dict[str, Any] = dict(layout=layout, threads=threads, num_envs=num_envs, num_steps=num_steps, epochs=epochs,
                  minibatches=minibatches, precision=precision, checkpoint_minutes=1e9)
    batch = num_envs * num_steps
    steps = (updates + 1) * batch  # per policy: one warm-up update, then the timed ones
    rates: list[StageRate] = []

    def add(method: str, stage: str, policies: int, history: Sequence[dict[str, float]], cpu_share: float,
            stage_budget: float | None = None) -> None:
        # The loop's own time (rollout to logging) of the timed updates; the CPU share of the whole call
        # converts it to the CPU time an idle core would need.
        rate = len(history) * batch * policies / sum(m["time/update"] for m in history)
        rates.append(StageRate(method, stage, rate, rate / cpu_share, policies, stage_budget))
        print(f"  {method:<4} {stage:<32} {rate:8,.0f} env steps/s ({rate / cpu_share:,.0f} per CPU s)", flush=True)

    with tempfile.TemporaryDirectory() as tmp:
        for method in methods:
            out = Path(tmp) / method
            if method in ("sp", "e3t"):
                config = e3t.TrainConfig(**{**e3t.algorithm_defaults(method), **common, "total_steps": steps,
                                            "pred_minibatches": minibatches})
                e3t.train(config, out=out, progress=False, max_updates=1)
                res, share = _timed(partial(e3t.train, config, out=out, resume=True, progress=False))
                add(method, "self-play" if method == "sp" else "mixture partner + predictor", 1, res.history, share)
            elif method in ("mep", "fcp"):
                train: Callable[..., RunResult] = mep.train if method == "mep" else fcp.train
                cfg: BaselineConfig = (mep.MEPConfig(**common, total_steps=steps, population=population)
                                       if method == "mep" else fcp.FCPConfig(**common, total_steps=steps,
                                                                             population=population))
                train(cfg, out=out, progress=False, max_updates=1)
                run, share = _timed(partial(train, cfg, out=out, resume=True, progress=False, max_updates=updates))
                add(method, "1: population + entropy bonus" if method == "mep" else "1: self-play seeds",
                    population, run.histories["population"], share)
                train(cfg, out=out, resume=True, progress=False, max_updates=1)
                run, share = _timed(partial(train, cfg, out=out, resume=True, progress=False))
                add(method, "2: ego vs prioritised pool" if method == "mep" else "2: best response vs pool",
                    1, run.histories["ego"], share, ego_budget if method == "mep" else None)
            else:
                pcfg = pbt.PBTConfig(**common, total_steps=steps, population=population, interval=1)
                pbt.train(pcfg, out=out, progress=False, max_updates=1)
                run, share = _timed(partial(pbt.train, pcfg, out=out, resume=True, progress=False))
                add("pbt", "population + replace-worst", population, run.histories["population"], share)
    print_table(rates, layout=layout, budget=budget, threads=threads, batch=batch, population=population,
                precision=precision, ego_budget=ego_budget)
    return rates


# The paper's step budgets: E3T's public code on cramped_room, and MEP's per population member. Its ego's
# budget is not given; it is taken to be the members' (REFERENCE.md).
PAPER_STEPS = {"e3t": 4.8e6, "mep": 1.1e7}


def e3t_over_mep_at_paper_steps(rates: Sequence[StageRate], *, cpu: bool = False) -> float | None:
    """E3T's time over MEP's at the paper's step budgets (``PAPER_STEPS``), from this run's measured rates:
    what the paper's 10.6% compares with, where Table 2's own ratio is at equal budgets per policy."""
    def hours(method: str) -> float:
        return sum(r.policies * PAPER_STEPS[method] / (r.steps_per_cpu_s if cpu else r.steps_per_s)
                   for r in rates if r.method == method)

    if not any(r.method == "e3t" for r in rates) or not any(r.method == "mep" for r in rates):
        return None
    return hours("e3t") / hours("mep")


def method_hours(rates: Sequence[StageRate], budget: float, *, cpu: bool = False) -> dict[str, float]:
    hours: dict[str, float] = {}
    for r in rates:
        hours[r.method] = hours.get(r.method, 0.0) + r.hours(budget, cpu=cpu)
    return hours


def print_table(rates: Sequence[StageRate], *, layout: str, budget: float, threads: int, batch: int,
                population: int, precision: str = "float32", ego_budget: float | None = None) -> None:
    ego = "" if ego_budget is None else f", {ego_budget:.3g} for MEP's ego"
    print(f"\nTraining throughput on {layout} ({threads} torch thread(s), {precision} convolutions, "
          f"batch {batch} steps per policy per update, "
          f"population {population}; hours for {budget:.3g} env steps per trained policy{ego}):")
    print(f"  {'method':<6} {'stage':<32} {'steps/s':>9} {'steps/CPU s':>12} {'policies':>9} {'hours':>7} "
          f"{'CPU hours':>10}")
    for r in rates:
        print(f"  {r.method:<6} {r.stage:<32} {r.steps_per_s:>9,.0f} {r.steps_per_cpu_s:>12,.0f} {r.policies:>9} "
              f"{r.hours(budget):>7.2f} {r.hours(budget, cpu=True):>10.2f}")
    wall, cpu = method_hours(rates, budget), method_hours(rates, budget, cpu=True)
    print(f"\nProjected wall time per method ({budget:.3g} env steps per trained policy{ego}; "
          "CPU hours = on an idle core):")
    for method in wall:
        print(f"  {method:<6} {wall[method]:8.2f} h   {cpu[method]:8.2f} CPU h")
    if "e3t" in wall and "mep" in wall:
        print(f"\nE3T / MEP time ratio: {wall['e3t'] / wall['mep']:.1%} by wall time, {cpu['e3t'] / cpu['mep']:.1%} "
              f"by CPU time (paper: 10.6%)")
        at_paper = e3t_over_mep_at_paper_steps(rates)
        print(f"At the paper's step budgets (E3T {PAPER_STEPS['e3t']:.1e}, MEP {PAPER_STEPS['mep']:.1e} per member "
              f"and for the ego): {at_paper:.1%} by wall time")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--layout", default="cramped_room")
    parser.add_argument("--updates", type=int, default=2, help="timed PPO updates per stage (after one warm-up)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--num-envs", type=int, default=30, help="environments per trained policy")
    parser.add_argument("--num-steps", type=int, default=400, help="rollout length")
    parser.add_argument("--epochs", type=int, default=8, help="PPO epochs")
    parser.add_argument("--minibatches", type=int, default=6, help="PPO minibatches (all methods)")
    parser.add_argument("--population", type=int, default=5, help="MEP / FCP / PBT population size")
    parser.add_argument("--budget", type=float, default=5e6, help="env steps per trained policy for the projection")
    parser.add_argument("--ego-budget", type=float, default=None,
                        help="env steps for MEP's ego in the projection (default: --budget; the shipped plan: 1e7)")
    parser.add_argument("--methods", default=",".join(METHODS), help=f"comma-separated: {', '.join(METHODS)}")
    parser.add_argument("--precision", default="float32", choices=PRECISIONS,
                        help="what the conv trunks compute in (all methods; auto: bfloat16 where the CPU has it)")
    parser.add_argument("--json", type=Path, default=None, help="also write the rates and projections to this file")


def run(args: argparse.Namespace) -> int:
    rates = bench_methods(layout=args.layout, updates=args.updates, threads=args.threads, num_envs=args.num_envs,
                  num_steps=args.num_steps, epochs=args.epochs, minibatches=args.minibatches,
                  population=args.population, budget=args.budget, ego_budget=args.ego_budget,
                  methods=tuple(m.strip() for m in args.methods.split(",") if m.strip()), precision=args.precision)
    if args.json is not None:
        wall, cpu = method_hours(rates, args.budget), method_hours(rates, args.budget, cpu=True)
        settings = {k: getattr(args, k) for k in ("layout", "updates", "threads", "num_envs", "num_steps", "epochs",
                                                  "minibatches", "population", "budget", "ego_budget", "precision")}
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({
            "settings": settings, "machine": machine_description(), "date": time.strftime("%Y-%m-%d"),
            "stages": [asdict(r) for r in rates], "hours": wall, "cpu_hours": cpu,
            "e3t_over_mep": {"wall": wall["e3t"] / wall["mep"], "cpu": cpu["e3t"] / cpu["mep"]}
            if "e3t" in wall and "mep" in wall else None,
            "e3t_over_mep_at_paper_steps": e3t_over_mep_at_paper_steps(rates)}, indent=2))
        print(f"wrote {args.json}")
    return 0
