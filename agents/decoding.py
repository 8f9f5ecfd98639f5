"""``python -m agents decoding``: the same agents played twice, sampling and taking the most likely action.

A shipped agent samples from its softmax, as human_aware_rl's agents do. An agent whose entropy bonus
annealed to 0 still spends some draws on actions it rarely needs, and with a human each costs a step;
the most likely action ("greedy") saves them and may instead leave the agent stuck where a draw would
have moved it on. This command measures which wins, per method, layout and partner
(docs/results/decoding.md holds the rule the shipped agents were decided by).

Only the agents change: partners (the proxies) sample as always. Both ways are played through the
evaluation harness, so the games are its games (cached under their own key: a greedy contestant's cache
identity says so, ``agents.eval_cache.contestant_identity``). Written to ``--out``: ``games.csv`` with a
``decoding`` column, and ``summary.csv`` / ``summary.md`` with the 5-layout averages both ways and the
difference, with which way each method's average with ``--decide-on`` is higher.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from agents.eval_cache import EvalCache, default_cache
from agents.evaluate import Contestant, available_cpus, evaluate, parse_layouts, parse_seats, plan, resolve, summarise

DECODINGS = ("sample", "greedy")


def greedy(contestant: Contestant) -> Contestant:
    """The same contestant taking its most likely action; its policy is a shallow copy (the networks are shared)."""
    policy = copy.copy(contestant.policy)
    policy.deterministic = True  # type: ignore[attr-defined]
    return dataclasses.replace(contestant, policy=policy)


def can_be_greedy(contestant: Contestant) -> bool:
    """Policies with a ``deterministic`` switch (the E3T network family: E3T, SP, MEP, FCP, PBT)."""
    return hasattr(contestant.policy, "deterministic")


def compare(summary: pd.DataFrame, *, decide_on: str) -> pd.DataFrame:
    """Per (method, partner, layout): the mean and SE sampling and greedy, greedy - sample, and, on the
    average rows with partner ``decide_on``, the way that scored higher."""
    wide = summary.pivot(index=["agent_method", "partner_method", "layout"], columns="decoding",
                         values=["mean", "se"])
    wide.columns = [f"{value}_{decoding}" for value, decoding in wide.columns]
    wide = wide.reset_index()
    wide["greedy_minus_sample"] = wide["mean_greedy"] - wide["mean_sample"]
    decides = (wide["partner_method"] == decide_on) & (wide["layout"] == "average")
    wide["higher"] = ""
    wide.loc[decides, "higher"] = wide.loc[decides, "greedy_minus_sample"].map(
        lambda d: "greedy" if d > 0 else "sample")
    return wide


def _fmt(mean: float, se: float) -> str:
    if math.isnan(mean):
        return "–"
    return f"{mean:.1f}" if math.isnan(se) else f"{mean:.1f} ± {se:.1f}"


def markdown(table: pd.DataFrame, *, layouts: Sequence[str]) -> str:
    """One table per partner: a row per method, each layout's sample / greedy means."""
    columns = [*layouts, "average"]
    out = []
    for partner, group in table.groupby("partner_method", sort=True):
        out += [f"### with partner {partner}", "", "| method | way | " + " | ".join(columns) + " |",
                "|---" * (len(columns) + 2) + "|"]
        for method, rows in group.groupby("agent_method", sort=True):
            by_layout = {r.layout: r for r in rows.itertuples()}
            for way in DECODINGS:
                cells = [_fmt(getattr(by_layout[c], f"mean_{way}"), getattr(by_layout[c], f"se_{way}"))
                         if c in by_layout else "–" for c in columns]
                out.append(f"| {method} | {way} | " + " | ".join(cells) + " |")
            diffs = [f"{by_layout[c].greedy_minus_sample:+.1f}" if c in by_layout else "–" for c in columns]
            out.append(f"| {method} | greedy − sample | " + " | ".join(diffs) + " |")
        out.append("")
    return "\n".join(out)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--agents", nargs="+", required=True, help="checkpoint files or folders")
    parser.add_argument("--partners", nargs="+", default=["bc_train", "h_proxy"],
                        help="h_proxy, bc_train, stay, random or checkpoint files or folders")
    parser.add_argument("--decide-on", default="bc_train",
                        help="the partner method whose 5-layout average says which way is higher")
    parser.add_argument("--layouts", nargs="+", default=["all"], help="layout names or 'all'")
    parser.add_argument("--episodes", type=int, default=40, help="games per (agent, partner, layout, seat, seed)")
    parser.add_argument("--seats", default="both", help="the agent's seat: both, 0 or 1")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0], help="evaluation seeds")
    parser.add_argument("--out", type=Path, default=Path("runs/decoding"), help="output folder")
    parser.add_argument("--workers", type=int, default=available_cpus(), help="processes playing games")
    parser.add_argument("--cache", type=Path, default=None, help="evaluation cache (default: as evaluate's)")
    parser.add_argument("--no-cache", action="store_true", help="play every game")
    parser.add_argument("--no-progress", action="store_true", help="no tqdm bar")


def run(args: argparse.Namespace) -> int:
    import torch

    torch.set_num_threads(1)
    try:
        layouts = parse_layouts(args.layouts)
        seats = parse_seats(args.seats)
        agents = resolve(args.agents, layouts=layouts)
        partners = resolve(args.partners, layouts=layouts)
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    skipped = [a.name for a in agents if not can_be_greedy(a)]
    if skipped:
        print(f"warning: {', '.join(skipped)} cannot take the most likely action; skipped", file=sys.stderr)
    agents = [a for a in agents if can_be_greedy(a)]
    if args.decide_on not in {p.method for p in partners}:
        print(f"error: --decide-on {args.decide_on!r} is not among the partners' methods "
              f"({', '.join(sorted({p.method for p in partners}))})", file=sys.stderr)
        return 2
    cache = None if args.no_cache else EvalCache(args.cache or default_cache())
    frames = []
    for way, players in (("sample", agents), ("greedy", [greedy(a) for a in agents])):
        tasks = plan(players, partners, layouts=layouts, seats=seats, seeds=args.seeds)
        if not tasks:
            print("error: no agent and partner share a layout in --layouts", file=sys.stderr)
            return 2
        print(f"{way}: {len(tasks)} batches of {args.episodes} games")
        result = evaluate(tasks, episodes=args.episodes, progress=not args.no_progress, cache=cache,
                          workers=args.workers)
        frames.append(result.games.assign(decoding=way))
    games = pd.concat(frames, ignore_index=True)
    summary = pd.concat([summarise(g, layouts=layouts).assign(decoding=way)
                         for way, g in games.groupby("decoding", sort=False)], ignore_index=True)
    table = compare(summary, decide_on=args.decide_on)
    args.out.mkdir(parents=True, exist_ok=True)
    games.to_csv(args.out / "games.csv", index=False)
    table.to_csv(args.out / "summary.csv", index=False)
    text = ("# Sampled against most likely actions\n\nEach cell: mean ± standard error over seed units, as in "
            "Table 2; the partners sample in both.\n\n" + markdown(table, layouts=layouts))
    decided = table[table["higher"] != ""]
    if not decided.empty:
        text += f"\nHigher 5-layout average with {args.decide_on}: " + ", ".join(
            f"{r.agent_method} {r.higher} ({r.greedy_minus_sample:+.1f})" for r in decided.itertuples()) + "\n"
    (args.out / "summary.md").write_text(text)
    print(text)
    print(f"wrote {args.out / 'games.csv'}, {args.out / 'summary.csv'}, {args.out / 'summary.md'}")
    return 0
