"""The evaluation harness: every (agent, partner, layout, seat) pair played in batch with the engine.

``python -m agents evaluate --agents PATH... --partners h_proxy|PATH... --layouts all --episodes 40
--seats both`` writes to ``--out``:

- ``games.csv``: one tidy row per game (agent, partner, layout, seat, seed, episode, sparse_return,
  plus the methods, the agent's training hours, its partner-prediction accuracy where it has one,
  and each role's sub-task counts, LABOUR_COLUMNS);
- ``summary.csv`` and ``summary.md``: the Table 2 style summary, per method and partner method, the
  mean and standard error over seeds per layout and over the 5-layout average, with training hours;
- ``labour.md``: who did what, per layout and seat (ingredients potted, dishes and soups picked up,
  soups delivered, objects put on and taken from counters, by the agent and by its partner), to
  see which side of a pair holds it back;
- ``handovers.csv`` and ``handovers.md``: the same counter puts and takes split by counter, to see
  where a hand-over fails (an agent that never looks where its partner puts things);
- ``bars.png`` (Figure 4(a)), ``crossplay.png`` (Figure 3(b)) and ``prediction.png`` (Figure 6),
  where the evaluated pairs allow them.

Seeds: a "seed" unit is one agent checkpoint (one training seed) under one evaluation seed; its
score is the mean over its episodes in the evaluated seats. The standard error is taken over those
units. The 5-layout average of a method is the mean of its layout means, with standard error
sqrt(sum of squared layout standard errors) / number of layouts (layouts are independent runs).

Determinism: the random streams of a game depend only on (seed, seat, role), so a pair's games do
not change with what else is evaluated in the same call. Policies are loaded with
``agents.checkpoint.load_policy``, the loader the study server uses, and play through
``agents.play`` (their batched path, or per-game sessions where they have none).

Cache: because of that, each (agent, partner, layout, seat, seed) batch is stored under ``--cache``
(default ``runs/eval_cache``) and read back while its checkpoints, layout, settings and the game code
are unchanged (``agents.eval_cache``); ``--no-cache`` replays everything.

Workers: the batches the cache lacks are played by ``--workers`` forked processes (default: one per
CPU this process may use). Each batch's games depend only on its own task, so the tables are the same
for any number of workers.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import multiprocessing
import os
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from agents.checkpoint import CheckpointError, load_policy, read_header
from agents.eval_cache import EvalCache, contestant_identity, default_cache
from agents.overcooked.engine import DEFAULT_HORIZON, Engine
from agents.overcooked.layouts import PAPER_LAYOUTS, Layout, load_layout
from agents.play import open_batched_session, play_games
from agents.policy import Policy, ScriptedPolicy

# Partner (and agent) names that are not checkpoint paths.
PROXY_SPLITS = {"h_proxy": "test", "bc_train": "train"}
SCRIPTED = ScriptedPolicy.KINDS
AGENTS_AS_PARTNERS = "agents"  # --partners agents: cross-play among the --agents
AGENT_ROLE, PARTNER_ROLE = 0, 1
# Keys of CheckpointHeader.metrics read as training wall time, in this order (hours, then seconds).
HOURS_KEYS = ("train_hours", "training_hours", "wall_hours", "hours")
SECONDS_KEYS = ("train_seconds", "training_seconds", "wall_s", "wall_seconds", "wall_time_s", "wall_time")
# Who did which sub-task, per game and role, with labour.md's short header for each: the engine's
# shaped-reward events (EVENT_NAMES order), deliveries, then GamesResult.counter_exchanges.
LABOUR_TASKS = {"ingredients_potted": "potted", "dishes_picked": "dishes", "soups_picked": "soups",
                "soups_delivered": "delivered", "counter_puts": "to counter", "counter_takes": "from counter"}
LABOUR_ROLES = ("agent", "partner")
LABOUR_COLUMNS = [f"{role}_{task}" for role in LABOUR_ROLES for task in LABOUR_TASKS]
GAME_COLUMNS = ["agent", "agent_method", "partner", "partner_method", "layout", "seat", "seed", "episode",
                "sparse_return", "partner_pred_accuracy", "agent_train_hours", "agent_steps", *LABOUR_COLUMNS]
# Hand-overs per counter: one row per (agent, partner, layout, seat, seed, role, counter) that the role
# used, with the mean objects per game it put on (puts) and took from (takes) that counter at (x, y).
HANDOVER_COLUMNS = ["agent", "agent_method", "partner", "partner_method", "layout", "seat", "seed", "role",
                    "x", "y", "puts", "takes"]


@dataclass(frozen=True)
class Contestant:
    """A policy taking part in evaluation, with the labels the tables and figures use."""

    name: str  # unique label, e.g. the checkpoint's file stem, or "h_proxy"
    method: str  # what the tables group by: the header's algorithm, "h_proxy", "bc_train", "stay", ...
    layout: str | None  # the layout it plays; None for layout-free scripted policies
    policy: Policy
    path: str | None = None
    train_hours: float | None = None
    seat_handling: str = "both"  # the header's: "both", or "0"/"1" for a policy trained in one seat only
    steps: int | None = None  # the header's training steps (accuracy against steps: Figure 6)


def train_hours(metrics: dict) -> float | None:
    """Training wall time in hours from a checkpoint header's metrics, or None if it records none."""
    for key in HOURS_KEYS:
        if isinstance(metrics.get(key), int | float):
            return float(metrics[key])
    for key in SECONDS_KEYS:
        if isinstance(metrics.get(key), int | float):
            return float(metrics[key]) / 3600.0
    return None


def _checkpoint_contestant(path: Path) -> Contestant:
    header = read_header(path)
    if header.rules != "paper":
        raise CheckpointError(path, f"trained under rules {header.rules!r}; the harness plays 'paper' rules")
    policy = load_policy(path)
    method = header.algorithm
    if method == "bc":
        method = {"test": "h_proxy", "train": "bc_train"}.get(str(header.config.get("split")), "bc")
    layout = load_layout(header.layout).name
    return Contestant(name=path.stem, method=method, layout=layout, policy=policy, path=str(path),
                      train_hours=train_hours(header.metrics), seat_handling=header.seat_handling,
                      steps=header.steps)


def _checkpoint_files(spec: str) -> list[Path]:
    path = Path(spec)
    if path.is_dir():
        files = sorted(path.glob("*.safetensors"))
        if not files:
            raise FileNotFoundError(f"{path} holds no .safetensors checkpoints")
        return files
    if not path.is_file():
        raise FileNotFoundError(f"{spec!r} is neither a checkpoint file or folder nor one of "
                                f"{', '.join([*PROXY_SPLITS, *SCRIPTED])}")
    return [path]


def resolve(specs: Sequence[str], *, layouts: Sequence[str], agents: Sequence[Contestant] = ()) -> list[Contestant]:
    """Contestants from command-line specs: checkpoint files or folders, h_proxy, bc_train, stay, random,
    and (for partners) ``agents``, meaning the agents themselves (cross-play)."""
    from agents.bc import proxy_path

    out: list[Contestant] = []
    for spec in specs:
        if spec in PROXY_SPLITS:
            for layout in layouts:
                c = _checkpoint_contestant(proxy_path(layout, PROXY_SPLITS[spec]))
                out.append(dataclasses.replace(c, name=spec, method=spec))
        elif spec in SCRIPTED:
            out.append(Contestant(name=spec, method=spec, layout=None, policy=ScriptedPolicy(spec)))
        elif spec == AGENTS_AS_PARTNERS:
            out.extend(agents)
        else:
            out.extend(_checkpoint_contestant(p) for p in _checkpoint_files(spec))
    unique: dict[tuple[str, str | None], Contestant] = {}
    for c in _named_by_folder_where_names_clash(out):
        key = (c.name, c.layout)
        if key in unique and not _same_file(unique[key].path, c.path):
            raise ValueError(f"two contestants are both called {c.name!r} on {c.layout}: "
                             f"{unique[key].path} and {c.path}")
        unique[key] = c
    return list(unique.values())


def _named_by_folder_where_names_clash(contestants: list[Contestant]) -> list[Contestant]:
    """Checkpoints of one name from different files become ``FOLDER/NAME`` (experiment folders ship
    agents under the names of the shipped ones, and comparing them is one command)."""
    paths: dict[tuple[str, str | None], set[Path]] = {}
    for c in contestants:
        if c.path is not None:
            paths.setdefault((c.name, c.layout), set()).add(Path(c.path).resolve())
    return [dataclasses.replace(c, name=f"{Path(c.path).parent.name}/{c.name}")
            if c.path is not None and len(paths[(c.name, c.layout)]) > 1 else c for c in contestants]


def _same_file(a: str | None, b: str | None) -> bool:
    return a == b or (a is not None and b is not None and Path(a).resolve() == Path(b).resolve())


def parse_layouts(names: Sequence[str]) -> list[str]:
    """'all' -> the five paper layouts; other names must load (the error lists the known ones)."""
    if "all" in names:
        return list(PAPER_LAYOUTS)
    return [load_layout(n).name for n in names]


def parse_seats(text: str) -> tuple[int, ...]:
    seats = {"both": (0, 1), "0": (0,), "1": (1,)}
    if text not in seats:
        raise ValueError(f"--seats must be one of {', '.join(seats)}, got {text!r}")
    return seats[text]


def session_seed(seed: int, seat: int, role: int) -> int:
    """The random stream of one role (agent or partner) in one seat under one evaluation seed."""
    return int(np.random.SeedSequence([seed, seat, role]).generate_state(1)[0])


@dataclass(frozen=True)
class Task:
    agent: Contestant
    partner: Contestant
    layout: str
    seat: int  # the agent's seat; the partner plays 1 - seat
    seed: int


def plan(agents: Sequence[Contestant], partners: Sequence[Contestant], *, layouts: Sequence[str],
         seats: Iterable[int], seeds: Iterable[int]) -> list[Task]:
    """Every (agent, partner, layout, seat, seed) where both play the layout."""
    seats, seeds = tuple(seats), tuple(seeds)
    tasks: list[Task] = []
    for layout in layouts:
        for a in agents:
            if a.layout not in (None, layout):
                continue
            for p in partners:
                if p.layout not in (None, layout):
                    continue
                tasks.extend(Task(a, p, layout, seat, seed) for seat in seats for seed in seeds)
    return tasks


@dataclass(frozen=True)
class Evaluation:
    games: pd.DataFrame  # one row per game, GAME_COLUMNS
    seconds: float  # wall time of playing
    handovers: pd.DataFrame  # per counter a role used, HANDOVER_COLUMNS

    @property
    def games_per_second(self) -> float:
        return len(self.games) / self.seconds if self.seconds > 0 else math.inf


def available_cpus() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def evaluate(tasks: Sequence[Task], *, episodes: int, horizon: int = DEFAULT_HORIZON,
             layout_objects: dict[str, Layout] | None = None, progress: bool = False,
             cache: EvalCache | None = None, workers: int = 1) -> Evaluation:
    """Play each task's ``episodes`` games in one batch; returns the tidy per-game table.

    With ``cache``, a task whose checkpoints, layout, settings and game code are unchanged since it was
    last played is read back instead of replayed (``agents.eval_cache``). With ``workers`` > 1 the
    batches to play are shared among that many forked processes (where the platform can fork)."""
    from tqdm import tqdm

    if episodes <= 0:
        raise ValueError(f"episodes must be positive, got {episodes}")
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    layout_objects = dict(layout_objects or {})
    engines: dict[str, Engine] = {}
    for name in dict.fromkeys(t.layout for t in tasks):
        layout = layout_objects.get(name) or load_layout(name)
        engines[name] = Engine(layout, rules="paper", horizon=horizon, auto_reset=False)
    start = time.perf_counter()
    frames: dict[int, tuple[pd.DataFrame, pd.DataFrame]] = {}
    keys: dict[int, str] = {}
    for i, task in enumerate(tasks):
        key = _cache_key(cache, task, engines[task.layout].layout, episodes=episodes, horizon=horizon)
        entry = (cache.load(key, games_columns=GAME_COLUMNS, handovers_columns=HANDOVER_COLUMNS)
                 if cache is not None and key is not None else None)
        if entry is not None:
            frames[i] = (_labelled(entry.games, task), _labelled(entry.handovers, task))
        elif key is not None:
            keys[i] = key
    to_play = [i for i in range(len(tasks)) if i not in frames]
    bar = tqdm(total=len(tasks), initial=len(frames), desc="evaluate", unit="batch", disable=not progress)
    for i, played in _play_all(tasks, to_play, engines, episodes, workers):
        frames[i] = played
        if cache is not None and i in keys:
            cache.store(keys[i], *played)
        bar.update()
    bar.close()
    seconds = time.perf_counter() - start
    return Evaluation(_concat([frames[i][0] for i in range(len(tasks))], GAME_COLUMNS), seconds,
                      _concat([frames[i][1] for i in range(len(tasks))], HANDOVER_COLUMNS))


# What forked workers play from: set before the pool forks, so tasks and policies are inherited, not pickled.
_FORKED: tuple[Sequence[Task], dict[str, Engine], int] | None = None


def _play_forked(i: int) -> tuple[int, tuple[pd.DataFrame, pd.DataFrame]]:
    assert _FORKED is not None, "a worker forked without its tasks"
    tasks, engines, episodes = _FORKED
    return i, _play(tasks[i], engines[tasks[i].layout], episodes)


def _start_worker() -> None:
    import torch

    torch.set_num_threads(1)  # the workers share the CPUs between them


def _play_all(tasks: Sequence[Task], indices: list[int], engines: dict[str, Engine], episodes: int,
              workers: int) -> Iterable[tuple[int, tuple[pd.DataFrame, pd.DataFrame]]]:
    """(index, frames) for each of ``indices``, as they finish."""
    workers = min(workers, len(indices))
    if workers <= 1 or "fork" not in multiprocessing.get_all_start_methods():
        for i in indices:
            yield i, _play(tasks[i], engines[tasks[i].layout], episodes)
        return
    global _FORKED
    _FORKED = (tasks, engines, episodes)
    try:
        with multiprocessing.get_context("fork").Pool(workers, initializer=_start_worker) as pool:
            yield from pool.imap_unordered(_play_forked, indices)
    finally:
        _FORKED = None


def _cache_key(cache: EvalCache | None, task: Task, layout: Layout, *, episodes: int, horizon: int) -> str | None:
    if cache is None:
        return None
    agent = contestant_identity(task.agent.path, task.agent.policy)
    partner = contestant_identity(task.partner.path, task.partner.policy)
    if agent is None or partner is None:
        return None
    return cache.key(agent=agent, partner=partner, layout=layout, seat=task.seat, seed=task.seed,
                     episodes=episodes, horizon=horizon)


def _labels(task: Task) -> dict:
    return {"agent": task.agent.name, "agent_method": task.agent.method, "partner": task.partner.name,
            "partner_method": task.partner.method, "layout": task.layout, "seat": task.seat, "seed": task.seed}


def _labelled(frame: pd.DataFrame, task: Task) -> pd.DataFrame:
    """A cached entry with this task's labels: names and methods may have changed, the games have not."""
    labels = _labels(task)
    if "agent_train_hours" in frame.columns:
        labels |= {"agent_train_hours": task.agent.train_hours, "agent_steps": task.agent.steps}
    return frame.assign(**labels)


def _concat(frames: list[pd.DataFrame], columns: list[str]) -> pd.DataFrame:
    frames = [f for f in frames if not f.empty]
    if not frames:
        return pd.DataFrame(columns=columns)
    return pd.concat(frames, ignore_index=True)[columns]


def _play(task: Task, engine: Engine, episodes: int) -> tuple[pd.DataFrame, pd.DataFrame]:
    """One task's games (GAME_COLUMNS) and its hand-overs per counter (HANDOVER_COLUMNS)."""
    agent = open_batched_session(task.agent.policy, layout=engine.layout, seat=task.seat, batch_size=episodes,
                                 seed=session_seed(task.seed, task.seat, AGENT_ROLE))
    partner = open_batched_session(task.partner.policy, layout=engine.layout, seat=1 - task.seat,
                                   batch_size=episodes, seed=session_seed(task.seed, task.seat, PARTNER_ROLE))
    pair = (agent, partner) if task.seat == 0 else (partner, agent)
    result = play_games(engine, pair, episodes)
    accuracy = np.full(episodes, np.nan)
    if result.prediction_hits is not None and result.prediction_counts is not None:
        counts = result.prediction_counts[:, task.seat]
        hits = result.prediction_hits[:, task.seat]
        accuracy = np.where(counts > 0, hits / np.maximum(counts, 1), np.nan)
    # (episodes, 2 roles, tasks): the agent's seat first, then the partner's
    labour = np.concatenate([result.events, result.deliveries[:, :, None], result.counter_exchanges],
                            axis=2)[:, [task.seat, 1 - task.seat]]
    labels = _labels(task)
    rows = [{**labels, "episode": episode, "sparse_return": float(result.sparse_return[episode]),
             "partner_pred_accuracy": float(accuracy[episode]),
             "agent_train_hours": task.agent.train_hours, "agent_steps": task.agent.steps,
             **dict(zip(LABOUR_COLUMNS, labour[episode].ravel().tolist(), strict=True))}
            for episode in range(episodes)]
    handovers = []
    traffic = result.counter_traffic[:, [task.seat, 1 - task.seat]].mean(axis=0)  # (roles, put/take, C)
    for role, per_role in zip(LABOUR_ROLES, traffic, strict=True):
        for (x, y), (puts, takes) in zip(result.counter_cells, per_role.T, strict=True):
            if puts or takes:
                handovers.append({**labels, "role": role, "x": x, "y": y, "puts": float(puts), "takes": float(takes)})
    return pd.DataFrame(rows, columns=GAME_COLUMNS), pd.DataFrame(handovers, columns=HANDOVER_COLUMNS)


# ---------------------------------------------------------------- summaries


def mean_and_se(values: Sequence[float] | np.ndarray) -> tuple[float, float]:
    """Mean and standard error (sample standard deviation / sqrt(n)); the error is NaN for n < 2."""
    v = np.asarray(values, dtype=np.float64)
    v = v[~np.isnan(v)]
    if len(v) == 0:
        return math.nan, math.nan
    if len(v) == 1:
        return float(v[0]), math.nan
    return float(v.mean()), float(v.std(ddof=1) / math.sqrt(len(v)))


def seed_scores(games: pd.DataFrame, value: str = "sparse_return") -> pd.DataFrame:
    """One row per seed unit (agent checkpoint x evaluation seed): the mean over its episodes and seats."""
    keys = ["agent_method", "partner_method", "layout", "agent", "seed"]
    return games.groupby(keys, as_index=False, sort=True)[value].mean()


def summarise(games: pd.DataFrame, *, layouts: Sequence[str] | None = None, value: str = "sparse_return",
              average_label: str = "average") -> pd.DataFrame:
    """Per (method, partner method): mean and SE over seed units per layout, and the layout average.

    Columns: agent_method, partner_method, layout, n_seeds, mean, se. The average row (layout
    ``average_label``) is present when the method was evaluated on every layout in ``layouts``
    (default: every layout in ``games``); its n_seeds is the number of layouts averaged.
    """
    units = seed_scores(games.dropna(subset=[value]), value)
    layouts = list(layouts) if layouts is not None else list(dict.fromkeys(games["layout"]))
    rows = []
    for (method, partner), group in units.groupby(["agent_method", "partner_method"], sort=True):
        per_layout = {}
        for layout in layouts:
            scores = group.loc[group["layout"] == layout, value].to_numpy()
            if len(scores) == 0:
                continue
            mean, se = mean_and_se(scores)
            per_layout[layout] = (mean, se)
            rows.append({"agent_method": method, "partner_method": partner, "layout": layout,
                         "n_seeds": len(scores), "mean": mean, "se": se})
        if len(per_layout) == len(layouts) and len(layouts) > 1:
            means = [m for m, _ in per_layout.values()]
            ses = [s for _, s in per_layout.values()]
            se = math.sqrt(sum(s * s for s in ses)) / len(ses)  # NaN if any layout lacks an error
            rows.append({"agent_method": method, "partner_method": partner, "layout": average_label,
                         "n_seeds": len(means), "mean": float(np.mean(means)), "se": se})
    return pd.DataFrame(rows, columns=["agent_method", "partner_method", "layout", "n_seeds", "mean", "se"])


def method_hours(games: pd.DataFrame, *, reference_layout: str = "cramped_room") -> dict[str, float]:
    """Mean training hours per method (on ``reference_layout`` as in Table 2, else over all layouts)."""
    hours: dict[str, float] = {}
    per_agent = games.dropna(subset=["agent_train_hours"]).drop_duplicates(["agent", "layout"])
    for method, group in per_agent.groupby("agent_method"):
        ref = group[group["layout"] == reference_layout]
        hours[str(method)] = float((ref if len(ref) else group)["agent_train_hours"].mean())
    return hours


def labour_markdown(games: pd.DataFrame) -> str:
    """Who did what: mean sub-task counts per game for the agent and its partner, per layout and seat.

    Tells apart the ways a pair can fail, e.g. on forced_coordination whether the agent's side
    supplies too few onions or the partner's side does not cook what it is given. Only the tasks
    ``games`` has columns for (an older games.csv has fewer); empty when it has none.
    """
    tasks = [t for t in LABOUR_TASKS if all(f"{role}_{t}" in games.columns for role in LABOUR_ROLES)]
    if not tasks:
        return ""
    columns = [f"{role}_{task}" for role in LABOUR_ROLES for task in tasks]
    keys = ["agent_method", "partner_method", "layout", "seat"]
    table = games.groupby(keys, sort=True)[["sparse_return", *columns]].mean().reset_index()
    header = ["method", "partner", "layout", "seat", "return",
              *[f"{role} {LABOUR_TASKS[task]}" for role in LABOUR_ROLES for task in tasks]]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in table.itertuples(index=False):
        values = [f"{getattr(row, column):.2f}" for column in columns]
        lines.append(f"| {row.agent_method} | {row.partner_method} | {row.layout} | {row.seat} | "
                     f"{row.sparse_return:.1f} | " + " | ".join(values) + " |")
    return "\n".join(lines) + "\n"


def handovers_markdown(handovers: pd.DataFrame, games: pd.DataFrame,
                       layout_objects: dict[str, Layout] | None = None) -> str:
    """Where hand-overs happen: per layout, objects put on / taken from each counter per game, by role.

    Rows are (method, partner, seat, role), averaged over the seed units (agent x evaluation seed) in
    ``games``, a unit that never used a counter counting as zero; columns are the counters anyone
    used, by (x, y) on the layout drawn above the table. Shows, e.g. on forced_coordination, whether
    an agent looks for objects on the counters its partner puts them on. Empty without hand-overs.
    """
    if handovers.empty:
        return ""
    keys = ["agent_method", "partner_method", "layout", "seat"]
    units = games.drop_duplicates([*keys, "agent", "seed"]).groupby(keys).size()
    out = []
    for layout, at_layout in handovers.groupby("layout", sort=False):
        cells = sorted({(int(x), int(y)) for x, y in zip(at_layout["x"], at_layout["y"], strict=True)},
                       key=lambda c: (c[1], c[0]))
        sums = at_layout.groupby([*keys, "role", "x", "y"])[["puts", "takes"]].sum()
        grid = (layout_objects or {}).get(str(layout)) or load_layout(str(layout))
        out.append(f"### {layout}\n\n```\n" + "\n".join(grid.grid) + "\n```\n")
        header = ["method", "partner", "seat", "role", *[f"{x},{y}" for x, y in cells]]
        out += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for (method, partner, seat), n in units.xs(layout, level="layout").items():
            for role in LABOUR_ROLES:
                values = []
                for x, y in cells:
                    key = (method, partner, layout, seat, role, x, y)
                    puts, takes = (sums.loc[key] / n).tolist() if key in sums.index else (0.0, 0.0)
                    values.append(f"{puts:.1f} / {takes:.1f}" if puts or takes else "")
                out.append(f"| {method} | {partner} | {seat} | {role} | " + " | ".join(values) + " |")
        out.append("")
    return "\n".join(out)


def _fmt(mean: float, se: float, digits: int = 1) -> str:
    if math.isnan(mean):
        return "–"
    return f"{mean:.{digits}f}" if math.isnan(se) else f"{mean:.{digits}f} ± {se:.{digits}f}"


def table2_markdown(summary: pd.DataFrame, hours: dict[str, float], *, layouts: Sequence[str],
                    digits: int = 1) -> str:
    """One Markdown table per partner method: rows are methods, columns hours, layouts, average."""
    out = []
    columns = [*layouts, "average"] if len(layouts) > 1 else list(layouts)
    for partner, group in summary.groupby("partner_method", sort=True):
        out.append(f"### with partner {partner}\n")
        out.append("| method | training hours | " + " | ".join(columns) + " |")
        out.append("|---" * (len(columns) + 2) + "|")
        for method, rows in group.groupby("agent_method", sort=True):
            cells = []
            for layout in columns:
                r = rows[rows["layout"] == layout]
                cells.append("–" if r.empty else _fmt(float(r["mean"].iloc[0]), float(r["se"].iloc[0]), digits))
            h = hours.get(str(method))
            out.append(f"| {method} | {'–' if h is None else f'{h:.3g}'} | " + " | ".join(cells) + " |")
        out.append("")
    return "\n".join(out)


def crossplay_matrix(games: pd.DataFrame, *, layout: str | None = None, normalise: str = "max") -> pd.DataFrame:
    """Mean sparse return of agent method (rows) with partner method (columns), among methods that
    appear on both sides; ``normalise``: 'max' divides by the largest cell (Figure 3(b)), 'self' each row
    by its own self-play cell, 'none' keeps raw returns."""
    g = games if layout is None else games[games["layout"] == layout]
    common = sorted(set(g["agent_method"]) & set(g["partner_method"]))
    g = g[g["agent_method"].isin(common) & g["partner_method"].isin(common)]
    if g.empty:
        return pd.DataFrame()
    if layout is None:  # average of per-layout means, so every layout weighs the same
        per_layout = g.groupby(["layout", "agent_method", "partner_method"])["sparse_return"].mean()
        raw = per_layout.groupby(["agent_method", "partner_method"]).mean().unstack()
    else:
        raw = g.groupby(["agent_method", "partner_method"])["sparse_return"].mean().unstack()
    raw = raw.reindex(index=common, columns=common)
    if normalise == "max":
        top = float(np.nanmax(raw.to_numpy()))
        return raw / top if top > 0 else raw
    if normalise == "self":
        diag = pd.Series(np.diag(raw.to_numpy()), index=raw.index)
        return raw.div(diag.where(diag > 0), axis=0)
    if normalise == "none":
        return raw
    raise ValueError(f"normalise must be 'max', 'self' or 'none', got {normalise!r}")


# ---------------------------------------------------------------- command line


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``python -m agents evaluate``."""
    parser.add_argument("--agents", nargs="+", default=[],
                        help="checkpoint files or folders (or h_proxy, bc_train, stay, random)")
    parser.add_argument("--partners", nargs="+", default=["h_proxy"],
                        help="h_proxy, bc_train, stay, random, 'agents' (cross-play among --agents), or "
                             "checkpoint files or folders")
    parser.add_argument("--layouts", nargs="+", default=["all"], help="layout names or 'all' (the five paper layouts)")
    parser.add_argument("--episodes", type=int, default=40, help="games per (agent, partner, layout, seat, seed)")
    parser.add_argument("--seats", default="both", help="the agent's seat: both, 0 or 1")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0], help="evaluation seeds")
    parser.add_argument("--horizon", type=int, default=DEFAULT_HORIZON, help="steps per game")
    parser.add_argument("--out", type=Path, default=Path("runs/evaluate"), help="output folder")
    parser.add_argument("--xp-normalise", choices=["max", "self", "none"], default="max",
                        help="cross-play heatmap normalisation (see crossplay_matrix)")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument("--workers", type=int, default=available_cpus(),
                        help="processes playing the batches the cache lacks (default: the CPUs this process "
                             "may use, %(default)s here)")
    parser.add_argument("--no-progress", action="store_true", help="no tqdm bar (for logs)")
    parser.add_argument("--no-plots", action="store_true", help="CSV and tables only")
    parser.add_argument("--cache", type=Path, default=None,
                        help="reuse games of unchanged (checkpoints, layout, settings, code) from this folder "
                             "(default: $E3T_EVAL_CACHE, else runs/eval_cache)")
    parser.add_argument("--no-cache", action="store_true", help="play every game, read and write no cache")
    parser.add_argument("--from-games", type=Path, default=None,
                        help="play nothing: rebuild the summary and figures from an earlier games.csv")


def run(args: argparse.Namespace) -> int:
    import torch

    from agents import plots

    torch.set_num_threads(args.threads)
    try:
        layouts = parse_layouts(args.layouts)
        seats = parse_seats(args.seats)
        if args.workers < 1:
            raise ValueError(f"--workers must be at least 1, got {args.workers}")
        if args.from_games is None and not args.agents:
            raise ValueError("give --agents (checkpoint files or folders, h_proxy, bc_train, stay, random)")
        agents = resolve(args.agents, layouts=layouts) if args.from_games is None else []
        partners = resolve(args.partners, layouts=layouts, agents=agents) if args.from_games is None else []
    except (ValueError, FileNotFoundError) as exc:  # LayoutError and CheckpointError are ValueErrors
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.from_games is not None:
        games = pd.read_csv(args.from_games)
        games = games[games["layout"].isin(layouts)]
        seconds, per_counter, cache = math.nan, None, None
    else:
        tasks = plan(agents, partners, layouts=layouts, seats=seats, seeds=args.seeds)
        played = [(c, set(seats)) for c in agents] + [(c, {1 - s for s in seats}) for c in partners]
        for c, c_seats in played:
            if c.seat_handling in ("0", "1") and c_seats != {int(c.seat_handling)}:
                print(f"warning: {c.name} was trained in seat {c.seat_handling} only; here it plays seats "
                      f"{sorted(c_seats)}", file=sys.stderr)
        unused = [a.name for a in agents if not any(t.agent is a for t in tasks)]
        if unused:
            print(f"warning: no partner shares a layout with {', '.join(unused)}; skipped", file=sys.stderr)
        if not tasks:
            print("error: nothing to evaluate (no agent and partner share a layout in --layouts)", file=sys.stderr)
            return 2
        cache = None if args.no_cache else EvalCache(args.cache or default_cache())
        result = evaluate(tasks, episodes=args.episodes, horizon=args.horizon, progress=not args.no_progress,
                          cache=cache, workers=args.workers)
        games, seconds, per_counter = result.games, result.seconds, result.handovers
        if cache is not None and cache.hits:
            print(f"{cache.hits} of {len(tasks)} evaluation batches read from {cache.root} (--no-cache to replay)")
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    if per_counter is not None:
        games.to_csv(out / "games.csv", index=False)
        per_counter.to_csv(out / "handovers.csv", index=False)
        handovers = handovers_markdown(per_counter, games)
        if handovers:
            (out / "handovers.md").write_text(
                "# Hand-overs per counter\n\nMean objects per game each role put on / took from each counter "
                "(columns: x,y on the layout above the table); seat is the agent's seat.\n\n" + handovers)
    summary = summarise(games, layouts=layouts)
    summary.to_csv(out / "summary.csv", index=False)
    table = table2_markdown(summary, method_hours(games), layouts=layouts)
    prediction = summarise(games, layouts=layouts, value="partner_pred_accuracy")
    text = (f"# Sparse return per {args.horizon}-step game\n\nEach cell: mean ± standard error over seed units "
            "(one per agent checkpoint and evaluation seed; no ± with a single unit). average: the mean of the "
            "layout means, error sqrt(sum of squared layout errors) / layouts. Training hours: the headers' "
            "wall time (on cramped_room where the method has it).\n\n" + table)
    if not prediction.empty:
        prediction.to_csv(out / "partner_prediction.csv", index=False)
        text += "\n## partner-prediction accuracy (argmax of the predicted partner action)\n\n"
        text += table2_markdown(prediction, {}, layouts=layouts, digits=3)
    (out / "summary.md").write_text(text)
    print(text)
    labour = labour_markdown(games)
    if labour:
        labour = ("# Who did what\n\nMean per game of each role's ingredients potted, useful dish pickups, soup "
                  "pickups, soups delivered, and objects put on counters and taken from them; seat is the "
                  "agent's seat.\n\n" + labour)
        (out / "labour.md").write_text(labour)
        print(labour)
    if not math.isnan(seconds) and not (cache is not None and cache.hits):  # a speed only when all was played
        print(f"{len(games)} games in {seconds:.1f} s: {len(games) / seconds:.1f} games/s "
              f"({len(games) * args.horizon / seconds:,.0f} steps/s)")
    if not args.no_plots:
        for path in plots.write_all(games, summary, prediction, out=out, layouts=layouts,
                                    normalise=args.xp_normalise):
            print(f"wrote {path}")
    print(f"wrote {out / 'games.csv'}, {out / 'summary.csv'}, {out / 'summary.md'}")
    return 0
