"""`python -m agents bench methods`: every stage is timed and the JSON records the settings it ran with."""

import json

from agents.__main__ import main


def test_bench_methods_times_each_stage_and_records_its_settings(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "methods", "--updates", "1", "--num-envs", "2", "--num-steps", "20", "--epochs", "1",
                 "--minibatches", "1", "--population", "2", "--methods", "sp,mep", "--precision", "bfloat16",
                 "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["settings"]["precision"] == "bfloat16" and result["settings"]["population"] == 2
    assert [(s["method"], s["policies"]) for s in result["stages"]] == [("sp", 1), ("mep", 2), ("mep", 1)]
    assert all(s["steps_per_s"] > 0 for s in result["stages"])
    # MEP's hours add its stages: two members and the ego, each at the budget.
    assert result["hours"]["mep"] > result["hours"]["sp"] > 0
    assert "bfloat16 convolutions" in capsys.readouterr().out
