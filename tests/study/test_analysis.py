import json
import runpy
import shutil
import sys
import warnings

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from study.analysis import QUESTIONNAIRE_FIGURE, REWARD_FIGURE, analyse, main, wilcoxon
from study.export_schema import ExportError
from study.protocol import load_protocol
from study.synthetic import generate_export
from tests.study.factories import EXAMPLE_PROTOCOL

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def markdown_table(report: str, header: str) -> list[dict[str, str]]:
    """The rows of the markdown table whose header line is ``header``."""
    lines = report.splitlines()
    start = lines.index(header)
    names = [c.strip() for c in header.strip("|").split("|")]
    rows = []
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        rows.append(dict(zip(names, (c.strip() for c in line.strip("|").split("|")), strict=True)))
    return rows


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    export = tmp_path_factory.mktemp("export")
    generate_export(out_dir=export, n_participants=20, seed=11, disconnect_rate=0.05, dropout_rate=0.1)
    out = tmp_path_factory.mktemp("analysis")
    result = analyse(export, out)
    rounds = pd.read_csv(export / "rounds.csv")
    answers = pd.read_csv(export / "questionnaires.csv", keep_default_na=False, na_values={"rating": [""]})
    return {"export": export, "out": out, "result": result, "report": result.report.read_text(),
            "summary": json.loads(result.summary_path.read_text()), "rounds": rounds,
            "completed": rounds[rounds["status"] == "completed"], "answers": answers}


def test_analysis_writes_both_figures_the_report_and_the_summary(study):
    names = sorted(p.name for p in study["out"].iterdir())
    assert names == sorted([REWARD_FIGURE, QUESTIONNAIRE_FIGURE, "report.md", "summary.json"])
    for figure in study["result"].figures:
        data = figure.read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 10_000


def test_the_synthetic_study_has_incidents_for_the_analysis_to_handle(study):
    assert (study["rounds"]["status"] != "completed").any()
    assert study["summary"]["participants"]["withdrawn"] >= 1


def test_the_reward_table_equals_a_pandas_computation_over_participants(study):
    completed = study["completed"]
    per_participant = completed.groupby(["layout", "agent", "participant_id"])["score"].mean()
    expected = per_participant.groupby(["layout", "agent"]).agg(["mean", "sem", "count"])
    n_rounds = completed.groupby(["layout", "agent"]).size()
    rows = markdown_table(study["report"], "| layout | agent | mean | s.e. | participants | rounds |")
    by_cell = {(r["layout"], r["agent"]): r for r in rows}
    summary = {(r["layout"], r["agent"]): r for r in study["summary"]["reward"]}
    assert len(expected) == 10
    for (layout, agent), values in expected.iterrows():
        row = by_cell[(layout, agent)]
        assert row["mean"] == f"{values['mean']:.2f}" and row["s.e."] == f"{values['sem']:.2f}"
        assert int(row["participants"]) == values["count"] and int(row["rounds"]) == n_rounds[(layout, agent)]
        assert summary[(layout, agent)]["mean"] == pytest.approx(values["mean"])
        assert summary[(layout, agent)]["se"] == pytest.approx(values["sem"])
    wide = per_participant.unstack("agent").dropna()  # the layouts each participant played with both
    overall = wide.groupby("participant_id").mean().mean()
    for agent, mean in overall.items():
        assert by_cell[("all layouts", agent)]["mean"] == f"{mean:.2f}"


def test_all_layouts_compares_each_participant_on_the_layouts_they_played_with_both_agents(study, tmp_path):
    """A participant who played one layout with e3t only must not have that layout in e3t's overall mean."""
    export = tmp_path / "export"
    shutil.copytree(study["export"], export)
    rounds = pd.read_csv(export / "rounds.csv")
    completed = rounds[rounds["status"] == "completed"]
    first = completed["participant_id"].iloc[0]
    layout = completed["layout"].iloc[0]
    lost = (rounds["participant_id"] == first) & (rounds["layout"] == layout) & (rounds["agent"] == "mep")
    rounds.loc[lost, "status"] = "disconnected"
    rounds.to_csv(export / "rounds.csv", index=False)
    kept = rounds[rounds["status"] == "completed"]
    per_layout = kept.groupby(["participant_id", "layout", "agent"])["score"].mean().unstack("agent")
    pooled = kept[kept["participant_id"] == first].groupby("agent")["score"].mean()
    paired = per_layout.loc[first].dropna().mean()
    assert pooled["e3t"] != pytest.approx(paired["e3t"])  # the lost layout changes the pooled mean
    means = per_layout.dropna().groupby("participant_id").mean()
    assert means.loc[first, "e3t"] == pytest.approx(paired["e3t"])

    summary = json.loads(analyse(export, tmp_path / "analysis").summary_path.read_text())
    overall = {r["agent"]: r for r in summary["reward"] if r["layout"] == "all layouts"}
    for agent in ("e3t", "mep"):
        assert overall[agent]["mean"] == pytest.approx(means[agent].mean())
        assert overall[agent]["rows"] == int(kept[kept["agent"] == agent].merge(
            per_layout.dropna().reset_index()[["participant_id", "layout"]]).shape[0])
    test = next(r for r in summary["reward_tests"] if r["layout"] == "all layouts")
    assert test["participants"] == len(means)


def test_the_paired_reward_tests_equal_scipy_wilcoxon_over_participants_means(study):
    completed = study["completed"]
    rows = {r["layout"]: r for r in markdown_table(
        study["report"], "| layout | agents | participants | mean a | mean b | mean difference | W | p |")}
    for layout, group in completed.groupby("layout"):
        wide = group.groupby(["participant_id", "agent"])["score"].mean().unstack().dropna()
        test = stats.wilcoxon(wide["e3t"], wide["mep"])
        row = rows[layout]
        assert row["agents"] == "e3t vs mep" and int(row["participants"]) == len(wide)
        assert row["W"] == f"{test.statistic:.1f}"
        assert float(row["p"]) == pytest.approx(test.pvalue, rel=1e-3, abs=1e-4)
        assert row["mean difference"] == f"{(wide['e3t'] - wide['mep']).mean():.2f}"
        summary = next(r for r in study["summary"]["reward_tests"] if r["layout"] == layout)
        assert summary["p_value"] == pytest.approx(test.pvalue)


def test_the_likert_table_and_tests_equal_pandas_and_scipy(study):
    likert = study["answers"][study["answers"]["kind"] == "likert"]
    per_participant = likert.groupby(["item_id", "agent", "participant_id"])["rating"].mean()
    expected = per_participant.groupby(["item_id", "agent"]).agg(["mean", "sem", "count"])
    rows = {(r["item"], r["agent"]): r for r in markdown_table(
        study["report"], "| item | agent | mean | s.e. | participants | ratings |")}
    for (item, agent), values in expected.iterrows():
        assert rows[(item, agent)]["mean"] == f"{values['mean']:.2f}"
        assert rows[(item, agent)]["s.e."] == f"{values['sem']:.2f}"
        assert int(rows[(item, agent)]["ratings"]) == ((likert["item_id"] == item) & (likert["agent"] == agent)).sum()
    tests = {r["item"]: r for r in study["summary"]["likert_tests"]}
    for item in ("intelligence", "coordination"):
        wide = per_participant[item].unstack("agent").dropna()
        assert tests[item]["p_value"] == pytest.approx(stats.wilcoxon(wide["e3t"], wide["mep"]).pvalue)


def test_the_preference_proportions_equal_pandas(study):
    preference = study["answers"][study["answers"]["kind"] == "preference"]
    rows = markdown_table(study["report"], "| layout | preferred | count | proportion | answers | participants |")
    by_cell = {(r["layout"], r["preferred"]): r for r in rows}
    for layout, group in [*preference.groupby("layout"), ("all layouts", preference)]:
        shares = group["agent"].value_counts(normalize=True)
        for agent, share in shares.items():
            assert by_cell[(layout, agent)]["proportion"] == f"{share:.3f}"
            assert int(by_cell[(layout, agent)]["answers"]) == len(group)


def test_the_report_says_how_many_participants_and_rounds_are_behind_each_figure(study):
    completed, answers = study["completed"], study["answers"]
    report = study["report"]
    assert (f"Behind the figure: {completed['participant_id'].nunique()} participants, "
            f"{len(completed)} completed rounds.") in report
    n_questionnaires = len(answers[["participant_id", "layout"]].drop_duplicates())
    assert (f"Behind the figure: {answers['participant_id'].nunique()} participants, {n_questionnaires} "
            f"questionnaires, {(answers['kind'] == 'likert').sum()} ratings, "
            f"{(answers['kind'] == 'preference').sum()} preference answers.") in report
    not_completed = (study["rounds"]["status"] != "completed").sum()
    assert f"{len(completed)} completed; {not_completed} attempts not completed" in report


def test_every_pair_of_three_agents_is_tested_and_no_preference_is_counted(tmp_path):
    export = tmp_path / "export"
    generate_export(out_dir=export, protocol=load_protocol(EXAMPLE_PROTOCOL), n_participants=12, seed=3,
                    disconnect_rate=0.0)
    summary = analyse(export, tmp_path / "out").summary
    pairs = {(r["layout"], r["a"], r["b"]) for r in summary["reward_tests"]}
    expected_pairs = {("e3t", "mep"), ("e3t", "sp"), ("mep", "sp")}
    assert pairs == {(lay, a, b) for lay in ("cramped_room", "coordination_ring", "all layouts")
                     for a, b in expected_pairs}
    assert {r["choice"] for r in summary["preference"]} == {"e3t", "mep", "sp", "no preference"}
    assert {r["item"] for r in summary["likert"]} == {"intelligence", "coordination", "trust"}


def test_a_missing_csv_is_an_error_naming_the_file(study, tmp_path):
    export = tmp_path / "export"
    shutil.copytree(study["export"], export)
    (export / "questionnaires.csv").unlink()
    with pytest.raises(ExportError, match=r"questionnaires\.csv: the questionnaires export is missing"):
        analyse(export, tmp_path / "out")


def test_a_csv_lacking_columns_is_an_error_naming_them(study, tmp_path):
    export = tmp_path / "export"
    shutil.copytree(study["export"], export)
    rounds = pd.read_csv(export / "rounds.csv").drop(columns=["score", "seat"])
    rounds.to_csv(export / "rounds.csv", index=False)
    with pytest.raises(ExportError, match=r"rounds\.csv: lacks the columns seat, score of the rounds table"):
        analyse(export, tmp_path / "out")


def test_a_csv_re_saved_with_a_byte_order_mark_reads_as_the_original(study, tmp_path):
    export = tmp_path / "export"
    shutil.copytree(study["export"], export)
    path = export / "rounds.csv"
    path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())
    summary = json.loads(analyse(export, tmp_path / "out").summary_path.read_text())
    assert summary["reward"] == study["summary"]["reward"]


def test_a_csv_that_is_not_text_is_an_error_naming_the_file(study, tmp_path):
    export = tmp_path / "export"
    shutil.copytree(study["export"], export)
    (export / "rounds.csv").write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe\x00binary")
    with pytest.raises(ExportError, match=r"rounds\.csv: not UTF-8 text"):
        analyse(export, tmp_path / "out")


def test_an_unknown_round_status_is_an_error(study, tmp_path):
    export = tmp_path / "export"
    shutil.copytree(study["export"], export)
    rounds = pd.read_csv(export / "rounds.csv", keep_default_na=False)
    rounds.loc[0, "status"] = "finished"
    rounds.to_csv(export / "rounds.csv", index=False)
    with pytest.raises(ExportError, match=r"column status has values \['finished'\]"):
        analyse(export, tmp_path / "out")


def test_the_command_line_reports_an_export_error_and_exits_with_two(tmp_path, capsys):
    assert main([str(tmp_path)]) == 2
    assert "error:" in capsys.readouterr().err


def test_python_m_study_analysis_writes_into_the_out_folder(study, tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["study.analysis", str(study["export"]), "--out", str(tmp_path)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # runpy: the module is already imported
        with pytest.raises(SystemExit) as exited:
            runpy.run_module("study.analysis", run_name="__main__")
    assert exited.value.code == 0
    assert (tmp_path / REWARD_FIGURE).is_file() and (tmp_path / "report.md").is_file()


def test_the_command_line_defaults_to_an_analysis_folder_inside_the_export(study, tmp_path):
    export = tmp_path / "export"
    shutil.copytree(study["export"], export)
    assert main([str(export)]) == 0
    assert (export / "analysis" / QUESTIONNAIRE_FIGURE).is_file()


@pytest.mark.parametrize("pairs", [
    ([3, 4, 4, 5, 2, 3], [2, 4, 3, 3, 3, 1]),  # a zero and ties: scipy's exact permutation path
    ([1.5, 2.0, 2.5, 4.0, 1.0, 3.5, 2.0], [1.0, 1.0, 1.0, 1.5, 2.0, 1.0, 1.0]),  # ties
    ([5.1, 3.2, 4.4, 6.0, 2.2, 3.9], [4.0, 3.0, 4.0, 4.1, 2.5, 3.1]),  # no ties: scipy's exact distribution
    (list(range(20)), [x - 0.5 * (x % 3) for x in range(20)]),  # larger with ties: scipy's normal approximation
])
def test_the_fast_wilcoxon_equals_scipy(pairs):
    a, b = (np.asarray(x, dtype=float) for x in pairs)
    expected = stats.wilcoxon(a, b)
    statistic, p = wilcoxon(a, b)
    assert statistic == pytest.approx(expected.statistic)
    assert p == pytest.approx(expected.pvalue, rel=1e-9)


def test_an_export_without_any_played_round_still_gives_both_figures_and_a_strict_json_summary(tmp_path):
    export = tmp_path / "export"
    generate_export(out_dir=export, n_participants=3, seed=0, dropout_rate=1.0)
    rounds = pd.read_csv(export / "rounds.csv")
    rounds.iloc[:0].to_csv(export / "rounds.csv", index=False)
    answers = pd.read_csv(export / "questionnaires.csv")
    answers.iloc[:0].to_csv(export / "questionnaires.csv", index=False)
    result = analyse(export, tmp_path / "out")
    assert all(p.read_bytes().startswith(PNG_MAGIC) for p in result.figures)
    assert "Behind the figure: 0 participants, 0 completed rounds." in result.report.read_text()
    json.loads(result.summary_path.read_text(), parse_constant=lambda c: pytest.fail(f"{c} in summary.json"))


def test_a_statistic_without_enough_participants_is_null_in_the_summary_and_a_dash_in_the_report(tmp_path):
    export = tmp_path / "export"
    generate_export(out_dir=export, n_participants=1, seed=0, disconnect_rate=0.0)
    result = analyse(export, tmp_path / "out")
    summary = json.loads(result.summary_path.read_text())
    assert all(row["se"] is None for row in summary["reward"])
    assert all(row["p_value"] is None for row in summary["reward_tests"])
    rows = markdown_table(result.report.read_text(), "| layout | agent | mean | s.e. | participants | rounds |")
    assert {row["s.e."] for row in rows} == {"–"}


def test_finished_only_leaves_out_the_participants_who_withdrew(study, tmp_path):
    participants = pd.read_csv(study["export"] / "participants.csv")
    finished = set(participants.loc[participants["stage"] == "done", "participant_id"])
    assert 0 < len(finished) < len(participants)
    assert main([str(study["export"]), "--out", str(tmp_path), "--finished-only"]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    completed = study["completed"][study["completed"]["participant_id"].isin(finished)]
    assert summary["rounds"]["completed"] == len(completed) == 30 * len(finished)
    assert summary["participants"]["enrolled"] == summary["participants"]["finished"] == len(finished)
    assert "data of participants who finished" in (tmp_path / "report.md").read_text()
