"""`python -m agents figures`: every figure the shipped set allows, and a reason for each one it cannot draw."""

import json
import shutil
from pathlib import Path

from agents.__main__ import main
from agents.e3t import SHIPPED_DIR
from agents.figures import missing_study_agents, shipped_models, training_cost_markdown
from study.synthetic import generate_export

SP = SHIPPED_DIR / "sp_cramped_room_s0.safetensors"
# the E3T cramped_room agent: shipped, or while it trains its committed latest checkpoint
E3T = next(p for p in (SHIPPED_DIR / "e3t_cramped_room_eps0.5_s0.safetensors",
                       SHIPPED_DIR / "partial" / "e3t_cramped_room_eps0.5_s0" / "checkpoint.safetensors")
           if p.is_file())


def _shipped(tmp_path: Path) -> Path:
    """A checkpoint folder holding a finished SP and E3T on cramped_room, an unfinished run, and a BC proxy."""
    directory = tmp_path / "ckpt"
    (directory / "metrics").mkdir(parents=True)
    shutil.copy(SP, directory / "sp.safetensors")
    shutil.copy(E3T, directory / "e3t.safetensors")
    (directory / "metrics" / "e3t_cr.csv").write_text(
        "step,charts/sparse_return,coord/partner_pred_accuracy\n12000,3.0,0.2\n24000,8.0,0.3\n")
    models = [{"name": "sp_cr", "file": "sp.safetensors", "algorithm": "sp", "layout": "cramped_room",
               "finished": True},
              {"name": "e3t_cr", "file": "e3t.safetensors", "algorithm": "e3t", "layout": "cramped_room",
               "finished": True},
              {"name": "mep_cr", "file": "partial/mep/resume.pt", "algorithm": "mep", "layout": "cramped_room",
               "finished": False},
              {"name": "bc_test_cr", "file": "bc.safetensors", "algorithm": "bc", "layout": "cramped_room",
               "finished": True}]
    (directory / "manifest.json").write_text(json.dumps({"models": models}))
    return directory


def test_only_finished_trained_agents_count_as_shipped(tmp_path):
    models = shipped_models(_shipped(tmp_path))
    assert [(m.name, m.algorithm) for m in models] == [("e3t_cr", "e3t"), ("sp_cr", "sp")]
    assert missing_study_agents(models, ["cramped_room", "forced_coordination"]) == [
        "e3t on forced_coordination", "mep on cramped_room", "mep on forced_coordination"]


def test_figures_draws_what_the_shipped_set_allows_and_says_why_it_skips_the_rest(tmp_path, capsys):
    out = tmp_path / "figures"
    bench = tmp_path / "bench.json"
    bench.write_text(json.dumps({"settings": {"layout": "cramped_room", "budget": 5e6, "threads": 1, "population": 5},
                                 "hours": {"e3t": 0.5, "mep": 2.0}, "cpu_hours": {"e3t": 0.5, "mep": 2.0},
                                 "e3t_over_mep": {"wall": 0.25, "cpu": 0.25}}))
    assert main(["figures", "--checkpoints", str(_shipped(tmp_path)), "--out", str(out), "--episodes", "1",
                 "--skip-matrix", "--bench-json", str(bench)]) == 0
    for name in ("table2.md", "h_proxy/bars.png", "h_proxy/prediction.png", "h_proxy/labour.md",
                 "crossplay/crossplay.png", "curves/cramped_room.png", "index.md"):
        assert (out / name).is_file(), name
    table = (out / "table2.md").read_text()
    assert "e3t" in table and "sp" in table and "114.1" in table  # ours, then the paper's row
    assert "| mep | 2.00 | 2.00 |" in table and "E3T / MEP: 25.0%" in table
    index = (out / "index.md").read_text()
    assert "| Figure 3(b) | `crossplay/crossplay.png` |" in index
    assert "mep on cramped_room" in index and "no --study-export given" in index and "--skip-matrix" in index


def test_figures_draws_the_study_figures_from_an_export(tmp_path):
    export = tmp_path / "export"
    generate_export(out_dir=export, n_participants=4, seed=0)
    out = tmp_path / "figures"
    assert main(["figures", "--checkpoints", str(tmp_path / "none"), "--out", str(out), "--skip-matrix",
                 "--study-export", str(export)]) == 0
    assert (out / "study" / "figure4b_reward.png").is_file() and (out / "study" / "figure9_questionnaire.png").is_file()
    assert "no finished trained agent" in (out / "index.md").read_text()


def test_training_cost_names_meps_own_ego_budget_only_when_the_bench_had_one():
    bench = {"settings": {"layout": "cramped_room", "budget": 5e6, "threads": 1, "population": 5},
             "hours": {"mep": 3.7}, "cpu_hours": {"mep": 3.6}}
    assert "for MEP's ego" not in training_cost_markdown(bench)
    bench["settings"]["ego_budget"] = 1e7
    assert "5e+06 env steps per trained policy (1e+07 for MEP's ego)" in training_cost_markdown(bench)


def test_training_cost_names_the_machine_the_bench_ran_on_when_it_recorded_one():
    bench = {"settings": {"layout": "cramped_room", "budget": 5e6, "threads": 1, "population": 5},
             "hours": {"mep": 2.1}, "cpu_hours": {"mep": 2.1}}
    assert "## Training cost on this machine (" in training_cost_markdown(bench)
    bench |= {"machine": "AMD EPYC, 2 cores", "date": "2026-12-24"}
    assert "## Training cost on AMD EPYC, 2 cores, 2026-12-24 (" in training_cost_markdown(bench)


def test_a_second_call_on_a_fresh_machine_replays_no_game_of_an_unchanged_agent(tmp_path, monkeypatch):
    import agents.evaluate as harness

    shipped, out = _shipped(tmp_path), tmp_path / "figures"
    argv = ["figures", "--checkpoints", str(shipped), "--out", str(out), "--episodes", "1", "--skip-matrix",
            "--workers", "1"]
    assert main([*argv, "--cache", str(tmp_path / "first_machine")]) == 0
    assert (out / "eval_cache" / "games.csv.gz").is_file()

    def refuse(*args, **kwargs):
        raise AssertionError("a game of an unchanged agent was played again")
    monkeypatch.setattr(harness, "play_games", refuse)
    assert main([*argv, "--cache", str(tmp_path / "fresh_machine")]) == 0
    assert "e3t" in (out / "table2.md").read_text()


def test_a_corrupt_packed_cache_is_replayed_with_a_warning_not_a_failure(tmp_path, capsys):
    out = tmp_path / "figures"
    (out / "eval_cache").mkdir(parents=True)
    for name in ("games.csv.gz", "handovers.csv.gz"):
        (out / "eval_cache" / name).write_bytes(b"not gzip")
    assert main(["figures", "--checkpoints", str(tmp_path / "none"), "--out", str(out), "--skip-matrix"]) == 0
    printed = capsys.readouterr().out
    assert "warning:" in printed and "eval_cache: the packed evaluation cache cannot be read" in printed


def test_training_cost_gives_the_ratio_at_the_papers_step_budgets_from_the_recorded_rates():
    bench = {"settings": {"layout": "cramped_room", "budget": 5e6, "threads": 1, "population": 5},
             "hours": {"e3t": 1.0, "mep": 5.0}, "cpu_hours": {"e3t": 1.0, "mep": 5.0},
             "stages": [{"method": "e3t", "stage": "e3t", "steps_per_s": 4.8e6 / 3600, "steps_per_cpu_s": 1.0,
                         "policies": 1, "budget": None},
                        {"method": "mep", "stage": "1", "steps_per_s": 6 * 1.1e7 / (10 * 3600),
                         "steps_per_cpu_s": 1.0, "policies": 6, "budget": None}]}
    assert "(E3T 4.8e+06 steps, MEP 1.1e+07 per member and, as assumed, for the ego): 10.0% of the wall time" \
        in training_cost_markdown(bench)
    del bench["stages"]
    assert "paper's step budgets" not in training_cost_markdown(bench)
