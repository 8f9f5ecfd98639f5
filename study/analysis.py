"""The paper's human-study figures and tests, from a study export.

``analyse(export_dir=..., out_dir=...)`` reads participants.csv, rounds.csv and questionnaires.csv
(see ``study.export_schema``) and writes:

- ``figure4b_reward.png``: mean reward per round per agent per layout, with standard errors (Figure 4(b));
- ``figure9_questionnaire.png``: mean Likert rating per agent per item with standard errors, and the
  proportion of questionnaires preferring each agent, per layout and overall (Figure 9);
- ``report.md``: the numbers behind both figures, paired Wilcoxon signed-rank tests per layout for every
  pair of agents, and the participants and rounds behind every figure; ``summary.json`` holds the same
  numbers unrounded.

Only completed rounds are scored (attempts that ended otherwise are counted, not averaged). The unit of
analysis is the participant: a participant's rounds with one agent on one layout are averaged first,
and means, standard errors and paired tests are taken over participants, since rounds of one
participant are not independent. Ratings are averaged the same way over a participant's layouts.

    python -m study.analysis EXPORT_DIR [--out OUT_DIR] [--finished-only]
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from scipy import stats

from agents.overcooked.layouts import PAPER_LAYOUTS
from study.export_schema import PARTICIPANTS, QUESTIONNAIRES, ROUND_STATUSES, ROUNDS, ExportError

REWARD_FIGURE = "figure4b_reward.png"
QUESTIONNAIRE_FIGURE = "figure9_questionnaire.png"
REPORT = "report.md"
SUMMARY = "summary.json"
ALL_LAYOUTS = "all layouts"
NO_PREFERENCE = "no preference"
ANSWER_KINDS = ("likert", "preference", "free_text")


@dataclass(frozen=True)
class AnalysisResult:
    """Paths written by ``analyse`` and the numbers in the report."""

    figures: tuple[Path, ...]
    report: Path
    summary_path: Path
    summary: dict[str, Any]


def analyse(export_dir: str | Path, out_dir: str | Path, *, finished_only: bool = False) -> AnalysisResult:
    """Read a study export and write the human-study figures, report.md and summary.json.

    With ``finished_only`` the data of participants who did not reach the end (withdrew, or are still
    playing) is left out; by default every completed round and submitted questionnaire counts.
    """
    export_dir, out_dir = Path(export_dir), Path(out_dir)
    participants = PARTICIPANTS.read(export_dir)
    rounds = ROUNDS.read(export_dir)
    answers = QUESTIONNAIRES.read(export_dir)
    _check_values(rounds, "status", ROUND_STATUSES, export_dir / ROUNDS.filename)
    _check_values(answers, "kind", ANSWER_KINDS, export_dir / QUESTIONNAIRES.filename)
    if finished_only:
        kept = set(participants.loc[participants["stage"] == "done", "participant_id"])
        participants = participants[participants["participant_id"].isin(kept)]
        rounds = rounds[rounds["participant_id"].isin(kept)]
        answers = answers[answers["participant_id"].isin(kept)]

    agents = _agent_order(rounds, answers)
    colours = _colours(rounds, agents)
    completed = rounds[rounds["status"] == "completed"]
    layouts = _layout_order(completed["layout"].unique().tolist())
    summary: dict[str, Any] = {
        "export_dir": str(export_dir),
        "included": "participants who finished" if finished_only else "every participant",
        "agents": agents,
        "layouts": layouts,
        "participants": _participant_counts(participants, completed),
        "rounds": {"completed": len(completed), "not_completed": len(rounds) - len(completed),
                   "not_completed_by_status": {k: int(v) for k, v in
                                               rounds.loc[rounds["status"] != "completed", "status"]
                                               .value_counts().sort_index().items()},
                   "skipped": int(participants["rounds_skipped"].sum())},
        "reward": _reward(completed, agents, layouts),
        "questionnaires": {"participants": int(answers["participant_id"].nunique()),
                           "questionnaires": len(answers[["participant_id", "layout"]].drop_duplicates()),
                           "ratings": int((answers["kind"] == "likert").sum()),
                           "preferences": int((answers["kind"] == "preference").sum())},
        "likert": _likert(answers, agents),
        "preference": _preference(answers, agents, layouts),
    }
    summary["reward_tests"] = _paired_tests(_participant_means(completed, value="score", by="layout"),
                                            agents, [*layouts, ALL_LAYOUTS], key="layout")
    likert = answers[answers["kind"] == "likert"]
    items = _in_order(likert["item_id"].tolist())
    summary["likert_tests"] = _paired_tests(_participant_means(likert, value="rating", by="item_id"),
                                            agents, items, key="item")
    out_dir.mkdir(parents=True, exist_ok=True)
    figures = (_reward_figure(summary, colours, out_dir / REWARD_FIGURE),
               _questionnaire_figure(summary, colours, out_dir / QUESTIONNAIRE_FIGURE))
    summary_path = out_dir / SUMMARY
    summary_path.write_text(json.dumps(_json_safe(summary), indent=2, allow_nan=False) + "\n")
    report = out_dir / REPORT
    report.write_text(_report(summary))
    return AnalysisResult(figures=figures, report=report, summary_path=summary_path, summary=summary)


def _json_safe(value: Any) -> Any:
    """NaN (a statistic that needs more data) becomes null, so summary.json is strict JSON."""
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_safe(v) for v in value]
    return value


def _check_values(frame: pd.DataFrame, column: str, allowed: tuple[str, ...], path: Path) -> None:
    bad = sorted(set(frame[column].dropna()) - set(allowed))
    if bad:
        raise ExportError(f"{path}: column {column} has values {bad}; expected {', '.join(allowed)}")


def _in_order(values: Sequence[Any]) -> list[Any]:
    return list(dict.fromkeys(values))


def _agent_order(rounds: pd.DataFrame, answers: pd.DataFrame) -> list[str]:
    """Agents in the order of their blinded labels (Agent A first)."""
    pairs = pd.concat([rounds[["agent", "agent_label"]], answers.loc[answers["kind"] == "likert",
                                                                     ["agent", "agent_label"]]])
    pairs = pairs.drop_duplicates().sort_values(["agent_label", "agent"])
    return _in_order(pairs["agent"].tolist())


def _colours(rounds: pd.DataFrame, agents: list[str]) -> dict[str, str]:
    first = rounds.drop_duplicates("agent").set_index("agent")["agent_colour"].to_dict()
    fallback = ["#1b9e77", "#7570b3", "#d95f02", "#e7298a", "#66a61e", "#e6ab02"]
    return {a: str(first.get(a, fallback[i % len(fallback)])) for i, a in enumerate(agents)}


def _layout_order(layouts: list[str]) -> list[str]:
    paper = [name for name in PAPER_LAYOUTS if name in layouts]
    return paper + sorted(set(layouts) - set(paper))


def _participant_counts(participants: pd.DataFrame, completed: pd.DataFrame) -> dict[str, int]:
    return {"enrolled": len(participants), "with_completed_rounds": int(completed["participant_id"].nunique()),
            "finished": int((participants["stage"] == "done").sum()),
            "withdrawn": int((participants["stage"] == "withdrawn").sum())}


def _on_layouts_with_every_agent(frame: pd.DataFrame) -> pd.DataFrame:
    """The rows of the layouts each participant played with every agent: what ALL_LAYOUTS compares.

    After a dropout or a lost round, a participant's rounds can cover a layout with one agent only;
    pooling those would compare the agents on different layouts, and layouts differ more than agents.
    """
    agents_played = frame.groupby(["layout", "participant_id"])["agent"].transform("nunique")
    return frame[agents_played == frame["agent"].nunique()]


def _participant_means(frame: pd.DataFrame, *, value: str, by: str) -> pd.DataFrame:
    """participant x agent mean of ``value`` per ``by`` level, plus (by layout) the ALL_LAYOUTS level:
    the mean of the participant's layout means over ``_on_layouts_with_every_agent``."""
    per = frame.groupby([by, "participant_id", "agent"])[value].mean().astype(float).reset_index()
    if by == "layout":
        paired = _on_layouts_with_every_agent(frame)
        layout_means = paired.groupby(["layout", "participant_id", "agent"])[value].mean().astype(float)
        overall = layout_means.groupby(["participant_id", "agent"]).mean().reset_index()
        overall[by] = ALL_LAYOUTS
        per = pd.concat([per, overall], ignore_index=True)
    return per


def _describe(values: pd.Series, n_rows: int) -> dict[str, Any]:
    n = len(values)
    mean = float(values.mean()) if n else math.nan
    se = float(values.std(ddof=1) / math.sqrt(n)) if n > 1 else math.nan
    return {"mean": mean, "se": se, "participants": n, "rows": n_rows}


def _reward(completed: pd.DataFrame, agents: list[str], layouts: list[str]) -> list[dict[str, Any]]:
    means = _participant_means(completed, value="score", by="layout")
    out = []
    for layout in [*layouts, ALL_LAYOUTS]:
        for agent in agents:
            cell = means[(means["layout"] == layout) & (means["agent"] == agent)]["score"]
            if layout == ALL_LAYOUTS:
                rows = _on_layouts_with_every_agent(completed)
                rows = rows[rows["agent"] == agent]
            else:
                rows = completed[(completed["agent"] == agent) & (completed["layout"] == layout)]
            if len(rows):
                out.append({"layout": layout, "agent": agent, **_describe(cell, len(rows))})
    return out


def _likert(answers: pd.DataFrame, agents: list[str]) -> list[dict[str, Any]]:
    likert = answers[answers["kind"] == "likert"]
    means = _participant_means(likert, value="rating", by="item_id")
    out = []
    for item in _in_order(likert["item_id"].tolist()):
        scale = int(likert.loc[likert["item_id"] == item, "scale"].max())
        for agent in agents:
            cell = means[(means["item_id"] == item) & (means["agent"] == agent)]["rating"]
            n_rows = int(((likert["item_id"] == item) & (likert["agent"] == agent)).sum())
            if n_rows:
                out.append({"item": item, "agent": agent, "scale": scale, **_describe(cell, n_rows)})
    return out


def _preference(answers: pd.DataFrame, agents: list[str], layouts: list[str]) -> list[dict[str, Any]]:
    pref = answers[answers["kind"] == "preference"].copy()
    pref["choice"] = pref["agent"].where(pref["agent"].fillna("") != "", NO_PREFERENCE)
    present = _layout_order(pref["layout"].unique().tolist())
    choices = agents + ([NO_PREFERENCE] if (pref["choice"] == NO_PREFERENCE).any() else [])
    out = []
    for layout in [*[lay for lay in layouts if lay in present], *[lay for lay in present if lay not in layouts],
                   ALL_LAYOUTS]:
        rows = pref if layout == ALL_LAYOUTS else pref[pref["layout"] == layout]
        total = len(rows)
        if not total:
            continue
        for choice in choices:
            count = int((rows["choice"] == choice).sum())
            out.append({"layout": layout, "choice": choice, "count": count, "proportion": count / total,
                        "responses": total, "participants": int(rows["participant_id"].nunique())})
    return out


def _paired_tests(means: pd.DataFrame, agents: list[str], levels: list[str], *, key: str) -> list[dict[str, Any]]:
    """Wilcoxon signed-rank test per level for every pair of agents, over participants who have both."""
    level_col = "layout" if key == "layout" else "item_id"
    value = "score" if key == "layout" else "rating"
    out = []
    for level in levels:
        wide = means[means[level_col] == level].pivot(index="participant_id", columns="agent", values=value)
        for a, b in itertools.combinations(agents, 2):
            if a not in wide or b not in wide:
                continue
            both = wide[[a, b]].dropna()
            diff = both[a] - both[b]
            row: dict[str, Any] = {key: level, "a": a, "b": b, "participants": len(both),
                                   "mean_a": float(both[a].mean()) if len(both) else math.nan,
                                   "mean_b": float(both[b].mean()) if len(both) else math.nan,
                                   "mean_difference": float(diff.mean()) if len(both) else math.nan,
                                   "statistic": math.nan, "p_value": math.nan}
            if len(both) >= 2 and (diff != 0).any():
                row["statistic"], row["p_value"] = wilcoxon(both[a].to_numpy(), both[b].to_numpy())
            out.append(row)
    return out


def wilcoxon(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Two-sided Wilcoxon signed-rank test of paired samples: (statistic, p), as ``scipy.stats.wilcoxon``.

    For 13 pairs or fewer with tied or zero differences scipy runs an exact permutation test over
    all 2^n sign flips, one slow statistic call per flip (seconds per test); this computes the same
    exact p-value in one matrix product. Everything else is scipy's own result.
    """
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    nonzero = d[d != 0]
    ranks = stats.rankdata(np.abs(nonzero))
    tied = len(np.unique(ranks)) < len(ranks) or len(nonzero) < len(d)
    if not (tied and len(d) <= 13):
        result = stats.wilcoxon(a, b)
        return float(result.statistic), float(result.pvalue)
    r_plus = float(ranks[nonzero > 0].sum())
    r_minus = float(ranks[nonzero < 0].sum())
    flips = (np.arange(2 ** len(ranks))[:, None] >> np.arange(len(ranks))) & 1
    null = flips @ ranks
    gamma = abs(np.finfo(float).eps * 100 * r_plus)
    p_less = float(np.mean(null <= r_plus + gamma))
    p_greater = float(np.mean(null >= r_plus - gamma))
    return min(r_plus, r_minus), min(1.0, 2 * min(p_less, p_greater))


def _reward_figure(summary: dict[str, Any], colours: dict[str, str], path: Path) -> Path:
    agents, layouts = summary["agents"], summary["layouts"]
    cells = {(r["layout"], r["agent"]): r for r in summary["reward"]}
    fig = Figure(figsize=(max(6.0, 1.6 * len(layouts) + 2), 4.2), layout="constrained")
    ax = fig.add_subplot()
    width = 0.8 / max(len(agents), 1)
    x = np.arange(len(layouts))
    for i, agent in enumerate(agents):
        rows = [cells.get((layout, agent)) for layout in layouts]
        heights = [r["mean"] if r else math.nan for r in rows]
        errors = [r["se"] if r and not math.isnan(r["se"]) else 0.0 for r in rows]
        ax.bar(x + (i - (len(agents) - 1) / 2) * width, heights, width, yerr=errors, capsize=3,
               color=colours[agent], label=agent)
    ax.set_xticks(x, [name.replace("_", "\n") for name in layouts])
    ax.set_ylabel("mean reward per round")
    n = summary["participants"]["with_completed_rounds"]
    ax.set_title(f"Reward with human partners (mean ± s.e. over {n} participants, "
                 f"{summary['rounds']['completed']} rounds)", fontsize=10)
    if not layouts:
        ax.text(0.5, 0.5, "no completed rounds", ha="center", va="center", transform=ax.transAxes)
    if agents:
        ax.legend(frameon=False)
    fig.savefig(path, dpi=120)
    return path


def _questionnaire_figure(summary: dict[str, Any], colours: dict[str, str], path: Path) -> Path:
    agents = summary["agents"]
    items = _in_order([r["item"] for r in summary["likert"]])
    panels = len(items) + 1
    fig = Figure(figsize=(3.2 * panels + 1, 4.2), layout="constrained")
    axes = fig.subplots(1, panels, squeeze=False)[0]
    cells = {(r["item"], r["agent"]): r for r in summary["likert"]}
    for ax, item in zip(axes, items, strict=False):
        rows = [cells.get((item, agent)) for agent in agents]
        ax.bar(range(len(agents)), [r["mean"] if r else math.nan for r in rows],
               yerr=[r["se"] if r and not math.isnan(r["se"]) else 0.0 for r in rows], capsize=4,
               color=[colours[a] for a in agents])
        scale = max(r["scale"] for r in rows if r)
        ax.set_ylim(1, scale + 0.3)
        ax.set_xticks(range(len(agents)), agents)
        n = max((r["participants"] for r in rows if r), default=0)
        ax.set_title(f"{item} (1-{scale}; n = {n})", fontsize=10)
    ax = axes[-1]
    pref = summary["preference"]
    levels = _in_order([r["layout"] for r in pref])
    choices = _in_order([r["choice"] for r in pref])
    left = np.zeros(len(levels))
    for choice in choices:
        widths = np.array([next((r["proportion"] for r in pref if r["layout"] == lvl and r["choice"] == choice), 0.0)
                           for lvl in levels])
        ax.barh(range(len(levels)), widths, left=left, color=colours.get(choice, "#bbbbbb"), label=choice)
        left += widths
    ax.set_yticks(range(len(levels)), [lvl.replace("_", " ") for lvl in levels])
    ax.invert_yaxis()
    ax.set_xlim(0, 1)
    ax.axvline(0.5, color="#444444", linewidth=0.8, linestyle=":")
    ax.set_xlabel("proportion of answers")
    responses = next((r["responses"] for r in pref if r["layout"] == ALL_LAYOUTS), 0)
    ax.set_title(f"preferred agent ({responses} answers)", fontsize=10)
    if choices:
        ax.legend(frameon=False, fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.16),
                  ncol=len(choices))
    if not items and not pref:
        ax.text(0.5, 0.5, "no questionnaire answers", ha="center", va="center", transform=ax.transAxes)
    q = summary["questionnaires"]
    fig.suptitle(f"Questionnaire (mean ± s.e. over participants; {q['participants']} participants, "
                 f"{q['questionnaires']} questionnaires)", fontsize=11)
    fig.savefig(path, dpi=120)
    return path


def _fmt(value: float, digits: int = 2) -> str:
    return "–" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.{digits}f}"


def _p(value: float) -> str:
    if math.isnan(value):
        return "–"
    return f"{value:.4f}" if value >= 1e-3 else f"{value:.1e}"


def _report(s: dict[str, Any]) -> str:
    p, r = s["participants"], s["rounds"]
    q = s["questionnaires"]
    lines = [
        "# Human study analysis", "",
        f"Export: `{s['export_dir']}`; data of {s['included']}.", "",
        f"- participants: {p['enrolled']} enrolled, {p['with_completed_rounds']} with completed rounds, "
        f"{p['finished']} finished, {p['withdrawn']} withdrawn",
        f"- rounds: {r['completed']} completed; {r['not_completed']} attempts not completed"
        f"{_breakdown(r['not_completed_by_status'])}; {r['skipped']} rounds skipped",
        "", "Means and standard errors are over participants (each participant's rounds, or ratings, with one",
        "agent averaged first). Tests are two-sided Wilcoxon signed-rank tests over participants who have",
        "both agents; \"–\" marks a value that needs more participants or non-zero differences. \"all layouts\"",
        "is each participant's mean of their layout means, over the layouts they played with every agent.", "",
        f"## Figure 4(b): reward per agent per layout ({REWARD_FIGURE})", "",
        f"Behind the figure: {p['with_completed_rounds']} participants, {r['completed']} completed rounds.", "",
        "| layout | agent | mean | s.e. | participants | rounds |", "|---|---|---|---|---|---|",
    ]
    lines += [f"| {row['layout']} | {row['agent']} | {_fmt(row['mean'])} | {_fmt(row['se'])} | "
              f"{row['participants']} | {row['rows']} |" for row in s["reward"]]
    lines += ["", "### Paired tests of reward", "",
              "| layout | agents | participants | mean a | mean b | mean difference | W | p |",
              "|---|---|---|---|---|---|---|---|"]
    lines += [f"| {row['layout']} | {row['a']} vs {row['b']} | {row['participants']} | {_fmt(row['mean_a'])} | "
              f"{_fmt(row['mean_b'])} | {_fmt(row['mean_difference'])} | {_fmt(row['statistic'], 1)} | "
              f"{_p(row['p_value'])} |" for row in s["reward_tests"]]
    lines += ["", f"## Figure 9: questionnaire ({QUESTIONNAIRE_FIGURE})", "",
              f"Behind the figure: {q['participants']} participants, {q['questionnaires']} questionnaires, "
              f"{q['ratings']} ratings, {q['preferences']} preference answers.", "",
              "| item | agent | mean | s.e. | participants | ratings |", "|---|---|---|---|---|---|"]
    lines += [f"| {row['item']} | {row['agent']} | {_fmt(row['mean'])} | {_fmt(row['se'])} | "
              f"{row['participants']} | {row['rows']} |" for row in s["likert"]]
    lines += ["", "### Paired tests of ratings", "",
              "| item | agents | participants | mean a | mean b | mean difference | W | p |",
              "|---|---|---|---|---|---|---|---|"]
    lines += [f"| {row['item']} | {row['a']} vs {row['b']} | {row['participants']} | {_fmt(row['mean_a'])} | "
              f"{_fmt(row['mean_b'])} | {_fmt(row['mean_difference'])} | {_fmt(row['statistic'], 1)} | "
              f"{_p(row['p_value'])} |" for row in s["likert_tests"]]
    lines += ["", "### Preference", "",
              "| layout | preferred | count | proportion | answers | participants |", "|---|---|---|---|---|---|"]
    lines += [f"| {row['layout']} | {row['choice']} | {row['count']} | {_fmt(row['proportion'], 3)} | "
              f"{row['responses']} | {row['participants']} |" for row in s["preference"]]
    return "\n".join(lines) + "\n"


def _breakdown(counts: dict[str, int]) -> str:
    return f" ({', '.join(f'{k} {v}' for k, v in counts.items())})" if counts else ""


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m study.analysis EXPORT_DIR [--out OUT_DIR]`` (also ``e3t-study analyse``)."""
    parser = argparse.ArgumentParser(prog="e3t-study analyse", description="Write the human-study figures "
                                                                           "and report from a study export.")
    parser.add_argument("export_dir", type=Path, help="folder holding participants.csv, rounds.csv, ...")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: EXPORT_DIR/analysis)")
    parser.add_argument("--finished-only", action="store_true",
                        help="leave out participants who did not finish the protocol")
    args = parser.parse_args(argv)
    out = args.out if args.out is not None else args.export_dir / "analysis"
    try:
        result = analyse(args.export_dir, out, finished_only=args.finished_only)
    except ExportError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for path in (*result.figures, result.report, result.summary_path):
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
