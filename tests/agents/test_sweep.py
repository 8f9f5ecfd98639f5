import dataclasses
import shutil
from pathlib import Path

import pytest

from agents.sweep import (
    FINAL_FILE,
    RESUME_FILE,
    SweepConfigError,
    expand,
    load_sweep_config,
    parse_sweep_config,
    run_sweep,
)

CONFIG = {
    "out": "OUT",
    "layouts": ["cramped_room", "forced_coordination"],
    "seeds": [0, 1],
    "steps": 1e5,
    "methods": [{"name": "e3t", "eps": [0.3, 0.5], "eps_by_layout": {"forced_coordination": 0.0}},
                {"name": "sp"}],
}


def _finish_run(argv) -> Path:
    """What a training command that completes leaves: its run folder with the final checkpoint."""
    folder = Path(argv[argv.index("--out") + 1])
    folder.mkdir(parents=True, exist_ok=True)
    (folder / FINAL_FILE).write_bytes(b"done")
    return folder


def _config(tmp_path: Path, **changes):
    data = {**CONFIG, "out": str(tmp_path / "sweep"), "shipped": str(tmp_path / "shipped"), **changes}
    return parse_sweep_config(data)


def test_a_sweep_expands_to_layouts_times_seeds_times_methods_times_eps(tmp_path):
    runs = expand(_config(tmp_path))
    names = [r.name for r in runs]
    # e3t: 2 eps on cramped_room, the override collapses both to eps 0 on forced_coordination.
    assert names == ["e3t_cramped_room_eps0.3_s0", "e3t_cramped_room_eps0.3_s1",
                     "e3t_cramped_room_eps0.5_s0", "e3t_cramped_room_eps0.5_s1",
                     "e3t_forced_coordination_eps0_s0", "e3t_forced_coordination_eps0_s1",
                     "sp_cramped_room_s0", "sp_cramped_room_s1", "sp_forced_coordination_s0",
                     "sp_forced_coordination_s1"]
    first = runs[0]
    assert first.argv[:2] == ("train", "e3t") and "--eps" in first.argv and "0.3" in first.argv
    assert first.argv[-2:] == ("--out", str(tmp_path / "sweep" / first.name))
    assert "--eps" not in runs[-1].argv and "--precision" not in first.argv
    bf16 = expand(_config(tmp_path, precision="bfloat16"))[0]
    assert bf16.argv[bf16.argv.index("--precision") + 1] == "bfloat16"


def test_a_method_may_have_its_own_seeds(tmp_path):
    config = _config(tmp_path, layouts=["cramped_room"], seeds=[0, 1, 2],
                     methods=[{"name": "mep", "seeds": [0]}, {"name": "sp"}])
    assert [r.name for r in expand(config)] == ["mep_cramped_room_s0", "sp_cramped_room_s0", "sp_cramped_room_s1",
                                                "sp_cramped_room_s2"]


def test_a_method_may_have_more_seeds_on_some_layouts(tmp_path):
    config = _config(tmp_path, layouts=["cramped_room", "forced_coordination"],
                     methods=[{"name": "mep", "seeds": [0], "seeds_by_layout": {"forced_coordination": [0, 1]}}])
    assert [r.name for r in expand(config)] == ["mep_cramped_room_s0", "mep_forced_coordination_s0",
                                                "mep_forced_coordination_s1"]


def test_a_tag_makes_two_variants_of_one_method_two_runs(tmp_path):
    config = _config(tmp_path, layouts=["coordination_ring"], seeds=[1],
                     methods=[{"name": "mep", "tag": "ego2", "args": ["--ego-seed", "2"]},
                              {"name": "mep", "tag": "ego3", "args": ["--ego-seed", "3"]},
                              {"name": "mep", "args": ["--ego-seed", "4"]}])
    runs = expand(config)
    assert [r.name for r in runs] == ["mep_coordination_ring_s1_ego2", "mep_coordination_ring_s1_ego3",
                                      "mep_coordination_ring_s1"]
    assert [r.argv[r.argv.index("--ego-seed") + 1] for r in runs] == ["2", "3", "4"]
    assert runs[0].folder == tmp_path / "sweep" / "mep_coordination_ring_s1_ego2"


def test_every_committed_sweep_config_expands_into_uniquely_named_runs():
    paths = sorted((Path(__file__).parents[2] / "agents" / "sweeps").glob("*.toml"))
    assert len(paths) >= 2
    for path in paths:
        runs = expand(load_sweep_config(path))
        assert runs and len({r.folder for r in runs}) == len(runs), path


def test_finished_runs_are_skipped_and_stopped_ones_resumed(tmp_path):
    config = _config(tmp_path, methods=[{"name": "sp"}], layouts=["cramped_room"], seeds=[0, 1, 2])
    finished, stopped, new = expand(config)
    finished.folder.mkdir(parents=True)
    (finished.folder / FINAL_FILE).write_bytes(b"x")
    stopped.folder.mkdir(parents=True)
    (stopped.folder / RESUME_FILE).write_bytes(b"x")
    seen: list[list[str]] = []

    def fake_executor(todo, cfg, on_done):
        for run in todo:
            seen.append(run.command())
            run.folder.mkdir(parents=True, exist_ok=True)
            (run.folder / FINAL_FILE).write_bytes(b"done")
        return [0] * len(todo)

    summary = run_sweep(config, executor=fake_executor, evaluate=False)
    assert summary["skipped"] == 1 and summary["ran"] == 2 and summary["failed"] == []
    assert seen[0][-1] == "--resume" and "--resume" not in seen[1]
    assert [r.status() for r in expand(config)] == ["finished"] * 3
    again = run_sweep(config, executor=fake_executor, evaluate=False)
    assert again["ran"] == 0 and len(seen) == 2


def test_a_failed_run_is_reported_by_name(tmp_path):
    config = _config(tmp_path, methods=[{"name": "sp"}], layouts=["cramped_room"], seeds=[0])
    summary = run_sweep(config, executor=lambda todo, cfg, on_done: [3] * len(todo), evaluate=False)
    assert summary["failed"] == ["sp_cramped_room_s0"]


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"layouts": ["cramped_rom"]}, "unknown layout 'cramped_rom'; known: asymmetric_advantages"),
        ({"seeds": []}, "seeds must be a non-empty list"),
        ({"steps": -1}, "steps must be a positive"),
        ({"methods": []}, "at least one method"),
        ({"colour": "red"}, "unknown keys"),
        ({"precision": "fp16"}, "precision must be one of float32, bfloat16"),
        ({"methods": [{"name": "sp", "seeds": [0.5]}]}, r"methods\[0\].seeds must be a non-empty list"),
        ({"methods": [{"name": "sp", "seeds_by_layout": {"cramped_room": []}}]},
         r"methods\[0\].seeds_by_layout.cramped_room must be a non-empty list"),
        ({"methods": [{"name": "sp", "seeds_by_layout": {"nowhere": [1]}}]}, "seeds_by_layout: unknown layout"),
        ({"methods": [{"name": "sp", "tag": "a/b"}]}, r"methods\[0\].tag must be letters, digits"),
    ],
)
def test_a_bad_sweep_config_says_which_key_is_wrong(tmp_path, changes, message):
    with pytest.raises(SweepConfigError, match=message):
        _config(tmp_path, **changes)


def test_a_stopped_run_committed_under_partial_is_resumed_on_a_fresh_machine(tmp_path):
    config = _config(tmp_path, methods=[{"name": "sp"}], layouts=["cramped_room"], seeds=[0],
                     partial=str(tmp_path / "partial"))
    (run,) = expand(config)
    committed = tmp_path / "partial" / run.name
    committed.mkdir(parents=True)
    (committed / RESUME_FILE).write_bytes(b"state")
    seen: list[list[str]] = []

    def fake_executor(todo, cfg, on_done):
        seen.extend(r.command() for r in todo)
        return [0] * len(todo)

    run_sweep(config, executor=fake_executor, evaluate=False)
    assert (run.folder / RESUME_FILE).read_bytes() == b"state"
    assert seen == [[*run.argv, "--resume"]]


def test_a_shipped_run_counts_as_finished_on_a_fresh_machine(tmp_path):
    config = _config(tmp_path, methods=[{"name": "sp"}], layouts=["cramped_room"], seeds=[0, 1])
    shipped_run, other = expand(config)
    (tmp_path / "shipped" / "metrics").mkdir(parents=True)
    (tmp_path / "shipped" / f"{shipped_run.name}.safetensors").write_bytes(b"weights")
    (tmp_path / "shipped" / "metrics" / f"{shipped_run.name}.csv").write_text("step\n1\n")
    seen: list[str] = []

    def fake_executor(todo, cfg, on_done):
        seen.extend(r.name for r in todo)
        return [0] * len(todo)

    summary = run_sweep(config, executor=fake_executor, evaluate=False)
    assert seen == [other.name] and summary["skipped"] == 1
    assert (shipped_run.folder / FINAL_FILE).read_bytes() == b"weights"
    assert (shipped_run.folder / "metrics.csv").read_text() == "step\n1\n"


def test_retrain_trains_a_shipped_run_anew_and_the_shipped_agent_stays_until_then(tmp_path):
    config = _config(tmp_path, methods=[{"name": "sp"}], layouts=["cramped_room"], seeds=[0, 1],
                     partial=str(tmp_path / "partial"))
    retrained, kept = expand(config)
    (tmp_path / "shipped").mkdir()
    for run in (retrained, kept):
        (tmp_path / "shipped" / f"{run.name}.safetensors").write_bytes(b"old weights")
    seen: list[list[str]] = []

    def fake_executor(todo, cfg, on_done):
        seen.extend(r.command() for r in todo)
        return [0] * len(todo)

    summary = run_sweep(config, executor=fake_executor, evaluate=False, retrain=[retrained.name])
    assert seen == [list(retrained.argv)] and summary["skipped"] == 1  # started fresh, not resumed; the other skipped
    assert not (retrained.folder / FINAL_FILE).exists()  # not seeded from the old checkpoint
    assert (tmp_path / "shipped" / f"{retrained.name}.safetensors").read_bytes() == b"old weights"


def test_retrain_sets_a_finished_run_folder_aside_instead_of_skipping_it(tmp_path):
    config = _config(tmp_path, methods=[{"name": "sp"}], layouts=["cramped_room"], seeds=[0])
    (run,) = expand(config)
    run.folder.mkdir(parents=True)
    (run.folder / FINAL_FILE).write_bytes(b"old weights")
    seen: list[str] = []

    def fake_executor(todo, cfg, on_done):
        seen.extend(r.name for r in todo)
        return [0] * len(todo)

    run_sweep(config, executor=fake_executor, evaluate=False, retrain=["sp_*"])
    assert seen == [run.name]
    kept = run.folder.with_name(run.folder.name + ".before-retrain")
    assert (kept / FINAL_FILE).read_bytes() == b"old weights"  # kept, not deleted


def test_a_committed_retrain_resumes_although_the_old_agent_is_still_shipped(tmp_path):
    config = _config(tmp_path, methods=[{"name": "sp"}], layouts=["cramped_room"], seeds=[0],
                     partial=str(tmp_path / "partial"))
    (run,) = expand(config)
    (tmp_path / "shipped").mkdir()
    (tmp_path / "shipped" / f"{run.name}.safetensors").write_bytes(b"old weights")
    (tmp_path / "partial" / run.name).mkdir(parents=True)
    (tmp_path / "partial" / run.name / RESUME_FILE).write_bytes(b"retrain state")
    seen: list[list[str]] = []

    def fake_executor(todo, cfg, on_done):
        seen.extend(r.command() for r in todo)
        return [0] * len(todo)

    run_sweep(config, executor=fake_executor, evaluate=False)  # no --retrain in the later session
    assert seen == [[*run.argv, "--resume"]]
    assert (run.folder / RESUME_FILE).read_bytes() == b"retrain state"


def test_only_runs_the_runs_whose_names_match(tmp_path):
    config = _config(tmp_path)
    seen: list[str] = []

    def fake_executor(todo, cfg, on_done):
        seen.extend(r.name for r in todo)
        return [0] * len(todo)

    run_sweep(config, executor=fake_executor, evaluate=False, only=["sp_*_s1", "e3t_forced*"])
    assert seen == ["e3t_forced_coordination_eps0_s0", "e3t_forced_coordination_eps0_s1", "sp_cramped_room_s1",
                    "sp_forced_coordination_s1"]


def test_only_that_matches_nothing_lists_the_runs(tmp_path, capsys):
    from agents.__main__ import main

    path = tmp_path / "sweep.toml"
    path.write_text(f'out = "{tmp_path / "sweep"}"\nlayouts = ["cramped_room"]\nseeds = [0]\nsteps = 1e5\n'
                    '[[methods]]\nname = "sp"\n')
    assert main(["sweep", str(path), "--dry-run", "--only", "mep_*"]) == 2
    err = capsys.readouterr().err
    assert "matches no run" in err and "sp_cramped_room_s0" in err


def test_a_run_stopped_by_a_signal_ends_a_serial_sweep_and_ships_its_state(tmp_path, monkeypatch):
    import agents.sweep as sweep

    config = _config(tmp_path, methods=[{"name": "sp"}], layouts=["cramped_room"], seeds=[0, 1, 2])
    started: list[str] = []

    def fake_train(argv):
        folder = Path(argv[argv.index("--out") + 1])
        started.append(folder.name)
        folder.mkdir(parents=True, exist_ok=True)
        (folder / RESUME_FILE).write_bytes(b"state")  # what SIGTERM leaves: resumable, not finished
        return 0

    shipped: list[str] = []
    monkeypatch.setattr(sweep, "_run_in_process", fake_train)
    monkeypatch.setattr("agents.e3t.ship_run", lambda folder, *, name, directory, partial: shipped.append(name))
    summary = run_sweep(config, executor=sweep.execute_serially, evaluate=False, ship_to=tmp_path / "ckpt")
    assert started == ["sp_cramped_room_s0"]  # the next runs were not started into a dying session
    assert summary["stopped"] == ["sp_cramped_room_s0"]
    assert summary["not_started"] == ["sp_cramped_room_s1", "sp_cramped_room_s2"] and summary["ran"] == 1
    assert summary["failed"] == [] and shipped == summary["shipped"] == ["sp_cramped_room_s0"]


def test_a_serial_sweep_ships_each_finished_run_before_starting_the_next(tmp_path, monkeypatch):
    import agents.sweep as sweep

    config = _config(tmp_path, methods=[{"name": "sp"}], layouts=["cramped_room"], seeds=[0, 1])
    shipped: list[str] = []
    shipped_when_started: list[list[str]] = []

    def fake_train(argv):
        shipped_when_started.append(list(shipped))
        _finish_run(argv)
        return 0

    monkeypatch.setattr(sweep, "_run_in_process", fake_train)
    monkeypatch.setattr("agents.e3t.ship_run", lambda folder, *, name, directory, partial: shipped.append(name))
    summary = run_sweep(config, executor=sweep.execute_serially, evaluate=False, ship_to=tmp_path / "ckpt")
    assert shipped_when_started == [[], ["sp_cramped_room_s0"]]
    assert summary["shipped"] == shipped == ["sp_cramped_room_s0", "sp_cramped_room_s1"]


def test_a_run_finished_outside_a_shipping_sweep_is_shipped_but_a_finished_shipped_agent_is_not_replaced(
        tmp_path, monkeypatch):
    """s0 finished in its folder while the manifest lists only its stopped state (trained on by hand, or its
    sweep killed before it shipped); s1's shipped agent is finished, perhaps adopted since, and stays."""
    import json

    import agents.sweep as sweep

    config = _config(tmp_path, methods=[{"name": "sp"}], layouts=["cramped_room"], seeds=[0, 1])
    for run in expand(config):
        _finish_run(run.argv)
    (tmp_path / "ckpt").mkdir()
    (tmp_path / "ckpt" / "manifest.json").write_text(json.dumps({"models": [
        {"name": "sp_cramped_room_s0", "finished": False}, {"name": "sp_cramped_room_s1", "finished": True}]}))

    def no_training(argv):
        raise AssertionError(f"nothing is left to train, yet it ran {argv}")

    shipped: list[str] = []
    monkeypatch.setattr(sweep, "_run_in_process", no_training)
    monkeypatch.setattr("agents.e3t.ship_run", lambda folder, *, name, directory, partial: shipped.append(name))
    summary = run_sweep(config, executor=sweep.execute_serially, evaluate=False, ship_to=tmp_path / "ckpt")
    assert summary["shipped"] == shipped == ["sp_cramped_room_s0"]
    run_sweep(config, executor=sweep.execute_serially, evaluate=False, ship_to=None)  # no --ship: ships nothing
    assert shipped == ["sp_cramped_room_s0"]


def test_the_ray_executor_runs_each_run_as_a_task_and_reports_each_as_it_ends(tmp_path):
    pytest.importorskip("ray")
    from agents.sweep import execute_with_ray

    config = _config(tmp_path, methods=[{"name": "sp"}], layouts=["cramped_room"], seeds=[0, 1])
    runs = expand(config)
    runs[1] = dataclasses.replace(runs[1], argv=("no-such-command",))  # exits 2: a failed run
    ended: list[str] = []
    codes = execute_with_ray([dataclasses.replace(runs[0], argv=("--help",)), runs[1]], config,
                             lambda run: ended.append(run.name))
    assert codes == [0, 2] and sorted(ended) == [r.name for r in runs]


def test_two_sweeps_over_one_plan_share_its_runs_instead_of_both_training_one(tmp_path, monkeypatch):
    import fcntl

    import agents.sweep as sweep

    config = _config(tmp_path, methods=[{"name": "sp"}], layouts=["cramped_room"], seeds=[0, 1])
    started: list[str] = []

    def fake_train(argv):
        started.append(_finish_run(argv).name)
        return 0

    shipped: list[str] = []
    monkeypatch.setattr(sweep, "_run_in_process", fake_train)
    monkeypatch.setattr("agents.e3t.ship_run", lambda folder, *, name, directory, partial: shipped.append(name))
    first = expand(config)[0]
    sweep.lock_path(first).parent.mkdir(parents=True)
    with sweep.lock_path(first).open("w") as other_sweep:  # another sweep is training s0
        fcntl.flock(other_sweep, fcntl.LOCK_EX | fcntl.LOCK_NB)
        summary = run_sweep(config, executor=sweep.execute_serially, evaluate=False, ship_to=tmp_path / "ckpt")
    assert started == ["sp_cramped_room_s1"] and shipped == ["sp_cramped_room_s1"]  # s0 neither trained nor shipped
    assert summary["busy"] == ["sp_cramped_room_s0"] and summary["failed"] == summary["stopped"] == []
    summary = run_sweep(config, executor=sweep.execute_serially, evaluate=False, ship_to=tmp_path / "ckpt")
    assert started == ["sp_cramped_room_s1", "sp_cramped_room_s0"] and summary["busy"] == []


def test_a_run_another_sweep_finished_meanwhile_is_not_trained_again(tmp_path, monkeypatch):
    import agents.sweep as sweep

    config = _config(tmp_path, methods=[{"name": "sp"}], layouts=["cramped_room"], seeds=[0])
    run = expand(config)[0]
    monkeypatch.setattr(sweep, "_run_in_process", lambda argv: pytest.fail("trained a finished run"))
    run.folder.mkdir(parents=True)
    (run.folder / FINAL_FILE).write_bytes(b"done")
    assert sweep.run_locked(run) == 0


def test_the_plan_says_which_shipped_agents_it_has_left_behind(tmp_path, capsys):
    import torch

    from agents.__main__ import main
    from agents.checkpoint import CheckpointHeader, save_checkpoint

    path = tmp_path / "sweep.toml"
    path.write_text(f'out = "{tmp_path / "sweep"}"\nshipped = "{tmp_path / "shipped"}"\nlayouts = ["cramped_room"]\n'
                    'seeds = [0, 1, 2]\nsteps = 1e5\n[[methods]]\nname = "mep"\nargs = ["--ego-steps", "2e5"]\n'
                    '[[methods]]\nname = "sp"\nseeds = [0]\n')
    shipped = {  # (steps, recorded config): s0's ego is short, s1 matches, s2 predates a changed default
        "mep_cramped_room_s0": (100_800, {"total_steps": 100_000}),
        "mep_cramped_room_s1": (201_600, {"total_steps": 100_000, "threads": 2}),  # machine settings may differ
        "mep_cramped_room_s2": (201_600, {"total_steps": 100_000, "snapshot_fractions": "0.33,0.67,1"}),
        "sp_cramped_room_s0": (100_800, {"total_steps": 100_000}),
    }
    for name, (steps, config) in shipped.items():
        save_checkpoint(tmp_path / "shipped" / f"{name}.safetensors", tensors={"w": torch.zeros(1)},
                        header=CheckpointHeader(algorithm=name[:3], layout="cramped_room", encoding="lossless-v1",
                                                network={}, steps=steps, config={"seed": int(name[-1]), **config}))

    def behind(*extra: str) -> list[str]:
        assert main(["sweep", str(path), "--dry-run", *extra]) == 0
        return [line for line in capsys.readouterr().out.splitlines() if line.startswith("behind")]

    lines = behind()
    assert len(lines) == 2
    assert "mep_cramped_room_s0: shipped with steps 100,800 < 200,000." in lines[0]
    assert "mep_cramped_room_s2: shipped with snapshot_fractions '0.33,0.67,1', plan '0,0.33,0.67,1'" in lines[1]
    assert len(behind("--retrain", "mep_cramped_room_s0")) == 1


def test_args_by_layout_reach_only_the_runs_on_that_layout(tmp_path):
    config = _config(tmp_path, methods=[{"name": "mep", "args": ["--ego-steps", "2e5"],
                                         "args_by_layout": {"forced_coordination": ["--no-pool-initial-weights"]}}],
                     seeds=[0])
    argv = {run.layout: run.argv for run in expand(config)}
    assert "--no-pool-initial-weights" in argv["forced_coordination"]
    assert "--no-pool-initial-weights" not in argv["cramped_room"]
    assert all("--ego-steps" in a for a in argv.values())
    with pytest.raises(SweepConfigError, match="args_by_layout: unknown layout 'nowhere'"):
        _config(tmp_path, methods=[{"name": "mep", "args_by_layout": {"nowhere": ["--x"]}}])


def test_ship_copies_into_the_configs_shipped_folder(tmp_path, monkeypatch):
    """An experiment sweep names its own shipped folder, so its agents stay out of agents/checkpoints."""
    import agents.sweep as sweep
    from agents.__main__ import main

    path = tmp_path / "sweep.toml"
    path.write_text(f'out = "{tmp_path / "sweep"}"\nshipped = "{tmp_path / "experiments"}"\n'
                    'layouts = ["cramped_room"]\nseeds = [0]\nsteps = 1e5\n[[methods]]\nname = "sp"\n')
    def fake_train(argv):
        _finish_run(argv)
        return 0

    directories: list[Path] = []
    monkeypatch.setattr(sweep, "_run_in_process", fake_train)
    monkeypatch.setattr("agents.e3t.ship_run",
                        lambda folder, *, name, directory, partial: directories.append(directory))
    assert main(["sweep", str(path), "--no-ray", "--no-evaluate", "--ship"]) == 0
    assert directories == [tmp_path / "experiments"]


def _sweep_with_its_own_partial_folder(tmp_path: Path) -> Path:
    """A one-run self-play sweep whose ``partial`` key points away from SHIPPED/partial, to STATE."""
    path = tmp_path / "sweep.toml"
    path.write_text(f'out = "{tmp_path / "sweep"}"\nshipped = "{tmp_path / "shipped"}"\n'
                    f'partial = "{tmp_path / "state"}"\n'
                    'layouts = ["cramped_room"]\nseeds = [0]\nsteps = 1e5\n[[methods]]\nname = "sp"\n')
    return path


def _stop_train(argv):
    """Stands in for a training run a signal stopped: resume state and config, no final checkpoint."""
    import json

    folder = Path(argv[argv.index("--out") + 1])
    folder.mkdir(parents=True, exist_ok=True)
    (folder / RESUME_FILE).write_bytes(b"state")
    (folder / "config.json").write_text(json.dumps({"algorithm": "sp", "layout": "cramped_room", "seed": 0}))
    return 0


def test_a_stopped_run_ships_its_state_to_the_configs_partial_folder_and_resumes_from_there(tmp_path, monkeypatch):
    """A config whose ``partial`` key points away from SHIPPED/partial keeps stopped state where the next
    sweep looks for it."""
    import json

    import agents.sweep as sweep
    from agents.__main__ import main

    path = _sweep_with_its_own_partial_folder(tmp_path)

    monkeypatch.setattr(sweep, "_run_in_process", _stop_train)
    main(["sweep", str(path), "--no-ray", "--no-evaluate", "--ship"])
    assert (tmp_path / "state" / "sp_cramped_room_s0" / RESUME_FILE).read_bytes() == b"state"
    assert not (tmp_path / "shipped" / "partial").exists()
    entry, = json.loads((tmp_path / "shipped" / "manifest.json").read_text())["models"]
    assert (tmp_path / "shipped" / entry["file"]).resolve() == (tmp_path / "state" / "sp_cramped_room_s0" / RESUME_FILE)

    shutil.rmtree(tmp_path / "sweep")  # a fresh machine: only the shipped and partial folders landed
    resumed: list[tuple[str, ...]] = []

    def resume_train(argv):
        folder = Path(argv[argv.index("--out") + 1])
        resumed.append((*argv, (folder / RESUME_FILE).read_text()))
        return 0

    monkeypatch.setattr(sweep, "_run_in_process", resume_train)
    main(["sweep", str(path), "--no-ray", "--no-evaluate"])
    (argv_and_state,) = resumed
    assert "--resume" in argv_and_state and argv_and_state[-1] == "state"


def test_a_stopped_runs_ship_line_names_the_partial_folder_not_the_shipped_one(tmp_path, monkeypatch, capsys):
    """The server loads what is in SHIPPED; a stopped run's state went to PARTIAL, and the log says so."""
    import agents.sweep as sweep
    from agents.__main__ import main

    path = _sweep_with_its_own_partial_folder(tmp_path)

    monkeypatch.setattr(sweep, "_run_in_process", _stop_train)
    main(["sweep", str(path), "--no-ray", "--no-evaluate", "--ship"])
    out = capsys.readouterr().out
    assert f"resumable state kept in {tmp_path / 'state'}: sp_cramped_room_s0" in out
    assert "shipped to" not in out
