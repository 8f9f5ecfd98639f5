"""Every figure of the paper the platform can produce, from one command: ``python -m agents figures``.

It redraws from what is committed (the shipped checkpoints, their training metrics, the BC proxies)
plus what is cheap to recompute (the matrix game), and, given ``--study-export``, the human-study
figures from a study export:

=====================  =========================================  ============================================
paper                  file under ``--out``                       input
=====================  =========================================  ============================================
Figure 3(a)            matrix/figure3a_matrix_crossplay.png       the 100x100 matrix game, trained in the call
Figure 7(b)            matrix/figure7b_eps_sweep.png              the same
Table 2                table2.md (also h_proxy/summary.md)        shipped checkpoints with H_proxy, both seats;
                                                                  training cost from ``--bench-json``
Figure 4(a)            h_proxy/bars.png                           the same
Figure 6               h_proxy/prediction.png                     the same (E3T's partner-prediction accuracy)
Figure 3(b)            crossplay/crossplay.png                    shipped checkpoints with each other
training curves        curves/<layout>.png                        agents/checkpoints/metrics/*.csv
Figure 4(b), Figure 9  study/figure4b_reward.png, ..._questionnaire  ``--study-export`` (``e3t-study export``)
=====================  =========================================  ============================================

The games played are packed into ``eval_cache/`` under ``--out`` (``agents.eval_cache``), and the next
call unpacks them first, so a fresh clone of the committed figures replays only the games of agents
that changed, not all of them (over an hour on a 2-core machine).

``index.md`` lists what was drawn, and what was skipped and why (a layout without a shipped MEP,
no study export given, ...), so a missing figure is never silent. The ablation figures (E3T(+R),
E3T(+P)) need their own training runs (``train e3t --no-use-predictor`` / ``--eps 0``) and are not
drawn from the shipped set.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from agents.bench_methods import PAPER_STEPS, StageRate, e3t_over_mep_at_paper_steps
from agents.e3t import MANIFEST_NAME, METRICS_DIR, SHIPPED_DIR, plot_runs
from agents.eval_cache import EvalCache, default_cache
from agents.evaluate import available_cpus
from agents.overcooked.layouts import PAPER_LAYOUTS

TRAINED_METHODS = ("e3t", "mep", "sp", "fcp", "pbt")
STUDY_METHODS = ("e3t", "mep")  # the study compares these two; each layout should have both
BENCH_JSON = Path("docs/results/bench_methods.json")
PACKED_CACHE = "eval_cache"  # under --out: the evaluation games behind the figures, for the next call
PAPER_TABLE2 = {"sp": (0.5, 65.8), "pbt": (2.7, 66.8), "fcp": (7.6, 71.7), "mep": (17.9, 89.7), "e3t": (1.9, 114.1)}


@dataclass(frozen=True)
class ShippedModel:
    name: str
    path: Path
    algorithm: str
    layout: str


@dataclass
class Index:
    """What the call drew and what it skipped, written as ``index.md``."""

    drawn: list[tuple[str, str]] = field(default_factory=list)  # (paper figure, file)
    skipped: list[tuple[str, str]] = field(default_factory=list)  # (paper figure, reason)

    def markdown(self, *, seconds: float) -> str:
        lines = ["# Figures", "", f"Written by `python -m agents figures` in {seconds:.0f} s.", "",
                 "| paper | file |", "|---|---|"]
        lines += [f"| {figure} | `{path}` |" for figure, path in self.drawn]
        if self.skipped:
            lines += ["", "## Not drawn", "", "| paper | why |", "|---|---|"]
            lines += [f"| {figure} | {reason} |" for figure, reason in self.skipped]
        return "\n".join(lines) + "\n"


def shipped_models(directory: Path = SHIPPED_DIR) -> list[ShippedModel]:
    """The finished trained agents in the manifest (not the BC proxies, not partial runs)."""
    manifest = directory / MANIFEST_NAME
    if not manifest.is_file():
        return []
    models = []
    for entry in json.loads(manifest.read_text())["models"]:
        if entry.get("finished") and entry.get("algorithm") in TRAINED_METHODS:
            models.append(ShippedModel(entry["name"], directory / entry["file"], entry["algorithm"], entry["layout"]))
    return sorted(models, key=lambda m: (m.algorithm, m.layout, m.name))


def missing_study_agents(models: Sequence[ShippedModel], layouts: Sequence[str]) -> list[str]:
    """'mep on counter_circuit', ... for every (study method, layout) without a shipped model."""
    have = {(m.algorithm, m.layout) for m in models}
    return [f"{method} on {layout}" for method in STUDY_METHODS for layout in layouts if (method, layout) not in have]


def training_cost_markdown(bench: dict) -> str:
    """Projected hours per method at equal step budgets, from ``bench methods --json``."""
    settings = bench["settings"]
    ego = f" ({settings['ego_budget']:.3g} for MEP's ego)" if settings.get("ego_budget") else ""
    machine = f"{bench['machine']}, {bench['date']}" if bench.get("machine") else "this machine"
    lines = [f"## Training cost on {machine} (`python -m agents bench methods`, {settings['layout']}, "
             f"{settings['budget']:.3g} env steps per trained policy{ego}, {settings['threads']} torch thread(s), "
             f"{settings.get('precision', 'float32')} convolutions, "
             f"population {settings['population']})", "", "| method | wall hours | CPU hours |", "|---|---|---|"]
    lines += [f"| {m} | {bench['hours'][m]:.2f} | {bench['cpu_hours'][m]:.2f} |" for m in bench["hours"]]
    ratio = bench.get("e3t_over_mep")
    if ratio:
        lines += ["", f"E3T / MEP: {ratio['wall']:.1%} of the wall time, {ratio['cpu']:.1%} of the CPU time "
                      "(paper: 10.6%, with MEP at 1.1e7 steps per member)."]
    stages = [StageRate(**stage) for stage in bench.get("stages", [])]
    at_paper = e3t_over_mep_at_paper_steps(stages)
    if at_paper is not None:
        lines += ["", f"At the paper's step budgets, from the same rates (E3T {PAPER_STEPS['e3t']:.1e} steps, MEP "
                      f"{PAPER_STEPS['mep']:.1e} per member and, as assumed, for the ego): {at_paper:.1%} of the "
                      "wall time."]
    return "\n".join(lines) + "\n"


def table2_with_paper(summary_md: str, bench: dict | None = None) -> str:
    """The harness's Table 2, the measured training cost when given, and the paper's row."""
    paper = " | ".join(f"{m}: {h} h / {r}" for m, (h, r) in PAPER_TABLE2.items())
    cost = "\n" + training_cost_markdown(bench) if bench else ""
    return (summary_md + cost + "\n## The paper's Table 2 (GPU hours on cramped_room / 5-layout average with "
            "H_proxy)\n\n" + paper + "\n")


def draw_curves(models: Sequence[ShippedModel], *, metrics_dir: Path, out: Path, index: Index) -> None:
    by_layout: dict[str, list[Path]] = defaultdict(list)
    for m in models:
        csv_path = metrics_dir / f"{m.name}.csv"
        if csv_path.is_file():
            by_layout[m.layout].append(csv_path)
    for layout, paths in sorted(by_layout.items()):
        path = out / "curves" / f"{layout}.png"
        plot_runs(paths, out=path)
        index.drawn.append((f"training curves, {layout}", str(path.relative_to(out))))
    if not by_layout:
        index.skipped.append(("training curves", f"no metrics under {metrics_dir} (ship runs with `agents ship`)"))


def run(args: argparse.Namespace) -> int:
    from agents.__main__ import main as agents_main

    start, started_at = time.perf_counter(), time.time()
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    index = Index()
    cache = None if args.no_cache else EvalCache(args.cache or default_cache())
    if cache is not None:
        try:
            if unpacked := cache.unpack(out / PACKED_CACHE):
                print(f"unpacked {unpacked} evaluation batches from {out / PACKED_CACHE} into {cache.root}")
        except ValueError as exc:  # the figures can still be drawn: their games are replayed
            print(f"warning: {exc}; replaying its games")
    models = shipped_models(args.checkpoints)
    layouts = [layout for layout in PAPER_LAYOUTS if any(m.layout == layout for m in models)]
    common = ["--episodes", str(args.episodes), "--seats", "both", "--no-progress", "--workers", str(args.workers),
              *(["--no-cache"] if cache is None else ["--cache", str(cache.root)])]

    if not args.skip_matrix:
        matrix_args = ["matrix", "--out", str(out / "matrix")] + (["--seeds", str(args.matrix_seeds)]
                                                                 if args.matrix_seeds else [])
        if agents_main(matrix_args) == 0:
            index.drawn += [("Figure 3(a)", "matrix/figure3a_matrix_crossplay.png"),
                            ("Figure 7(b)", "matrix/figure7b_eps_sweep.png")]
        else:
            index.skipped.append(("Figure 3(a), 7(b)", "the matrix game failed (see the log)"))
    else:
        index.skipped.append(("Figure 3(a), 7(b)", "--skip-matrix"))

    if models:
        files = [str(m.path) for m in models]
        code = agents_main(["evaluate", "--agents", *files, "--partners", "h_proxy", "--layouts", *layouts,
                            *common, "--out", str(out / "h_proxy")])
        if code == 0:
            summary = (out / "h_proxy" / "summary.md").read_text()
            bench = json.loads(args.bench_json.read_text()) if args.bench_json.is_file() else None
            (out / "table2.md").write_text(table2_with_paper(summary, bench))
            index.drawn += [("Table 2", "table2.md"), ("Figure 4(a)", "h_proxy/bars.png"),
                            ("who did what with H_proxy (not in the paper)", "h_proxy/labour.md")]
            if (out / "h_proxy" / "handovers.md").is_file():
                index.drawn.append(("hand-overs per counter with H_proxy (not in the paper)", "h_proxy/handovers.md"))
            if (out / "h_proxy" / "prediction.png").is_file():
                index.drawn.append(("Figure 6", "h_proxy/prediction.png"))
        else:
            index.skipped.append(("Table 2, Figure 4(a), 6", "the H_proxy evaluation failed (see the log)"))
        if len({m.algorithm for m in models}) > 1:
            code = agents_main(["evaluate", "--agents", *files, "--partners", "agents", "--layouts", *layouts,
                                *common, "--out", str(out / "crossplay")])
            if code == 0 and (out / "crossplay" / "crossplay.png").is_file():
                index.drawn.append(("Figure 3(b)", "crossplay/crossplay.png"))
            else:
                index.skipped.append(("Figure 3(b)", "the cross-play evaluation failed (see the log)"))
        else:
            index.skipped.append(("Figure 3(b)", "cross-play needs shipped agents of two methods or more"))
        missing = missing_study_agents(models, PAPER_LAYOUTS)
        if missing:
            index.skipped.append(("Table 2, Figure 4(a) (complete)",
                                  "not yet trained and shipped: " + ", ".join(missing)))
        draw_curves(models, metrics_dir=args.checkpoints / METRICS_DIR, out=out, index=index)
        if cache is not None:
            packed = cache.pack(out / PACKED_CACHE, since=started_at)
            print(f"packed the {packed} evaluation batches behind these figures into {out / PACKED_CACHE}")
    else:
        index.skipped.append(("Table 2, Figures 3(b), 4(a), 6, curves",
                              f"no finished trained agent in {args.checkpoints / MANIFEST_NAME}"))

    if args.study_export is not None:
        from study.analysis import ExportError, analyse

        try:
            result = analyse(args.study_export, out / "study")
            index.drawn += [("Figure 4(b) / 9", str(Path(p).relative_to(out))) for p in result.figures]
        except ExportError as exc:
            index.skipped.append(("Figure 4(b), 9", f"the study export cannot be read: {exc}"))
    else:
        index.skipped.append(("Figure 4(b), 9", "no --study-export given (`e3t-study export --out DIR` writes one)"))

    text = index.markdown(seconds=time.perf_counter() - start)
    (out / "index.md").write_text(text)
    print(text)
    print(f"wrote {out / 'index.md'}")
    return 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("runs/figures"), help="output folder")
    parser.add_argument("--checkpoints", type=Path, default=SHIPPED_DIR,
                        help="folder with manifest.json and the shipped checkpoints (default: agents/checkpoints)")
    parser.add_argument("--episodes", type=int, default=40, help="games per (agent, partner, layout, seat)")
    parser.add_argument("--study-export", type=Path, default=None,
                        help="a study export folder (participants.csv, rounds.csv, ...) for Figures 4(b) and 9")
    parser.add_argument("--bench-json", type=Path, default=BENCH_JSON,
                        help="training-cost figures for Table 2 (`bench methods --json`; default: %(default)s)")
    parser.add_argument("--cache", type=Path, default=None,
                        help="evaluation cache: games of unchanged agents are read back "
                             "(default: $E3T_EVAL_CACHE, else runs/eval_cache)")
    parser.add_argument("--no-cache", action="store_true", help="replay every evaluation game")
    parser.add_argument("--workers", type=int, default=available_cpus(),
                        help="processes playing evaluation batches (default: the CPUs this process may use, "
                             "%(default)s here)")
    parser.add_argument("--skip-matrix", action="store_true", help="do not retrain the matrix game")
    parser.add_argument("--matrix-seeds", type=int, default=None, help="seeds per matrix-game method (default: 10)")
