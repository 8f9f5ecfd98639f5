"""`python -m agents bench methods`: every stage is timed and the JSON records the settings and machine it ran with."""

import json
import os

import pytest

from agents.__main__ import main


def test_bench_methods_times_each_stage_and_records_its_settings(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "methods", "--updates", "1", "--num-envs", "2", "--num-steps", "20", "--epochs", "1",
                 "--minibatches", "1", "--population", "2", "--methods", "sp,mep", "--precision", "bfloat16",
                 "--budget", "1e6", "--ego-budget", "3e6", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["settings"]["precision"] == "bfloat16" and result["settings"]["population"] == 2
    assert [(s["method"], s["policies"]) for s in result["stages"]] == [("sp", 1), ("mep", 2), ("mep", 1)]
    assert all(s["steps_per_s"] > 0 for s in result["stages"])
    # MEP's hours add its stages: two members at the budget and the ego at its own budget.
    members, ego = result["stages"][1]["steps_per_s"], result["stages"][2]["steps_per_s"]
    assert result["hours"]["mep"] == pytest.approx((2 * 1e6 / members + 3e6 / ego) / 3600)
    assert result["hours"]["sp"] == pytest.approx(1e6 / result["stages"][0]["steps_per_s"] / 3600)
    assert result["settings"]["ego_budget"] == 3e6
    assert result["machine"].endswith(f"{os.cpu_count()} cores") and len(result["date"]) == 10
    printed = capsys.readouterr().out
    assert "bfloat16 convolutions" in printed and "3e+06 for MEP's ego" in printed


def test_the_ratio_at_the_papers_step_budgets_uses_the_measured_rates_and_the_papers_steps():
    from agents.bench_methods import StageRate, e3t_over_mep_at_paper_steps

    hour = 3600.0
    rates = [StageRate("e3t", "mixture partner + predictor", 4.8e6 / hour, 4.8e6 / hour / 2, 1),  # 1 h (2 CPU h)
             StageRate("mep", "1: population + entropy bonus", 5 * 1.1e7 / (8 * hour), 1.0, 5),  # 8 h
             StageRate("mep", "2: ego vs prioritised pool", 1.1e7 / (2 * hour), 1.0, 1, budget=1e7)]  # 2 h
    # The ego's own projection budget (1e7) is not the paper's: the ratio uses 1.1e7 for it.
    assert e3t_over_mep_at_paper_steps(rates) == pytest.approx(0.1)
    # By CPU time: E3T's 2 CPU hours against MEP's 6 x 1.1e7 steps at 1 step per CPU second.
    assert e3t_over_mep_at_paper_steps(rates, cpu=True) == pytest.approx(2 * hour / (6 * 1.1e7))
    assert e3t_over_mep_at_paper_steps(rates[1:]) is None
