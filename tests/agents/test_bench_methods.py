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
