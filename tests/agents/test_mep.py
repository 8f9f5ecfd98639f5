"""MEP on Overcooked: the entropy bonus in the population's step, prioritised partner sampling, tiny runs."""

import dataclasses
import json
import math
import re

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

import agents
from agents.__main__ import main
from agents.checkpoint import read_header
from agents.e3t import read_metrics
from agents.mep import MEPConfig, pool_paths, train
from agents.networks import NetworkConfig, PolicyNet
from agents.overcooked import Engine, parse_grid
from agents.overcooked.encoding import LosslessEncoder
from agents.partner_pool import PartnerReturns
from agents.policy import PolicySession
from agents.population_loop import act_population, restore_initial_snapshots
from tests.agents.conftest import TINY_GRID

TINY = parse_grid(TINY_GRID.split("/"), name="tiny")


def _constant_policy(probs: list[float]) -> PolicyNet:
    """A policy net that ignores its observation: zero weights, the log-probabilities as the logits' bias."""
    net = PolicyNet(NetworkConfig(in_channels=26, height=TINY.height, width=TINY.width, action_input=False))
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
        net.logits.bias.copy_(torch.tensor(probs).log())
    return net


def test_population_step_adds_minus_log_of_the_members_mean_probability_of_the_action_taken():
    # Member 0 prefers north (0.5), member 1 interact (0.5), everything else 0.1: the population's
    # mean probability is 0.3 for north and interact and 0.1 for the other four actions.
    nets = [_constant_policy([0.5, 0.1, 0.1, 0.1, 0.1, 0.1]), _constant_policy([0.1, 0.1, 0.1, 0.1, 0.1, 0.5])]
    engine = Engine(TINY, horizon=30)
    obs = torch.from_numpy(LosslessEncoder(engine).encode(engine.reset(64)))  # (64, 2, 26, H, W) real views
    seats = np.arange(64) % 2
    action, logprob, _, _, bonus = act_population(
        nets, ego_obs=obs[np.arange(64), seats], partner_obs=obs[np.arange(64), 1 - seats],
        partner=np.arange(64) // 32, envs_per_member=32, entropy_coef=0.01, generator=torch.Generator().manual_seed(0))
    expected = torch.where((action == 0) | (action == 5), -0.01 * math.log(0.3), -0.01 * math.log(0.1))
    torch.testing.assert_close(bonus, expected)
    assert sorted({round(b, 6) for b in bonus.tolist()}) == [0.01204, 0.023026]  # both kinds were drawn
    # Each env's ego action is its owner's (envs 0-31 member 0, 32-63 member 1).
    owner_probs = torch.tensor([[0.5, 0.1, 0.1, 0.1, 0.1, 0.1], [0.1, 0.1, 0.1, 0.1, 0.1, 0.5]])[np.arange(64) // 32]
    torch.testing.assert_close(logprob, owner_probs.gather(1, action.unsqueeze(1)).squeeze(1).log())


def test_population_step_without_the_bonus_adds_nothing():
    nets = [_constant_policy([0.5, 0.1, 0.1, 0.1, 0.1, 0.1]), _constant_policy([0.1, 0.1, 0.1, 0.1, 0.1, 0.5])]
    engine = Engine(TINY, horizon=30)
    obs = torch.from_numpy(LosslessEncoder(engine).encode(engine.reset(4)))
    *_, bonus = act_population(nets, ego_obs=obs[:, 0], partner_obs=obs[:, 1], partner=np.array([0, 0, 1, 1]),
                               envs_per_member=2, entropy_coef=0.0, generator=torch.Generator().manual_seed(0))
    assert bonus.tolist() == [0.0] * 4


def test_stage_two_draws_the_partner_the_ego_does_worst_with_most_often():
    returns = PartnerReturns(3, window=2)
    for partner, value in ((0, 10.0), (1, 40.0), (2, 20.0), (1, 60.0), (1, 20.0)):  # partner 1's window: 60, 20
        returns.add(partner, value)
    assert returns.means().tolist() == [10.0, 40.0, 20.0]
    # rank(1 / return): partner 0 is worst (rank 3), then 2 (rank 2), then 1 (rank 1); alpha 3 cubes them.
    assert returns.probs(3.0) == pytest.approx([27 / 36, 1 / 36, 8 / 36])
    assert returns.probs(0.0) == pytest.approx([1 / 3] * 3)


def test_stage_two_ranks_a_partner_not_played_yet_as_the_worst():
    returns = PartnerReturns(4, window=5)
    assert returns.probs(3.0) == pytest.approx([0.25] * 4)  # nothing played: all tie
    returns.add(0, 0.0)
    returns.add(1, 20.0)
    returns.add(2, 40.0)
    assert returns.probs(3.0) == pytest.approx(np.array([27, 8, 1, 64]) / 100)


def test_a_partner_is_scoreless_once_its_whole_window_of_games_returned_zero():
    returns = PartnerReturns(3, window=2)
    returns.add(0, 0.0)
    assert returns.scoreless() == []  # one game is not a full window
    for partner, value in ((0, 0.0), (1, 0.0), (1, 20.0), (2, 20.0), (2, 0.0)):
        returns.add(partner, value)
    assert returns.scoreless() == [0]
    for _ in range(2):  # partner 2's window rolls over to two zeros; partner 0 scores once
        returns.add(2, 0.0)
    returns.add(0, 20.0)
    assert returns.scoreless() == [2]


def test_the_shaping_anneal_pauses_at_its_hold_only_while_a_partner_is_scoreless_before_halfway():
    from agents.partner_pool import shaping_clock_after

    step = dict(steps=100, horizon=1000)  # the weight falls by 0.1 an update
    assert shaping_clock_after(500, hold=None, scoreless=True, before_halfway=True, **step) == 600
    assert shaping_clock_after(500, hold=0.5, scoreless=True, before_halfway=True, **step) == 500  # 0.4 < 0.5
    assert shaping_clock_after(400, hold=0.5, scoreless=True, before_halfway=True, **step) == 500  # 0.5 is not
    assert shaping_clock_after(500, hold=0.5, scoreless=False, before_halfway=True, **step) == 600
    assert shaping_clock_after(500, hold=0.5, scoreless=True, before_halfway=False, **step) == 600


def test_a_held_ego_keeps_its_shaping_while_its_partners_are_scoreless_and_resumes_the_same(tmp_path):
    # A 10-step game cannot finish a soup, so after the first update there is always a scoreless partner.
    args = ("--horizon", "10", "--return-window", "1", "--steps", "320", "--ego-shaping-horizon", "320")
    assert main(_tiny_args(tmp_path / "plain", *args)) == 0
    assert main(_tiny_args(tmp_path / "held", *args, "--ego-shaping-hold", "0.8")) == 0
    weights = {run: [r["charts/shaping_weight"] for r in read_metrics(tmp_path / run / "metrics.csv")]
               for run in ("plain", "held")}
    assert weights["plain"] == [1.0, 0.75, 0.5, 0.25]
    assert weights["held"] == [1.0, 1.0, 0.75, 0.5]  # paused after update 1; free again from halfway (update 2)
    config = MEPConfig(layout="tiny", layout_grid=TINY_GRID, horizon=10, num_envs=4, num_steps=20, total_steps=320,
                       epochs=2, minibatches=2, threads=1, population=3, seed=5, return_window=1,
                       ego_shaping_horizon=320, ego_shaping_hold=0.8)
    split = tmp_path / "split"
    train(config, out=split, progress=False, max_updates=5)  # stage 1's 4 updates, then the ego's first
    assert train(config, out=split, resume=True, progress=False).done
    assert [r["charts/shaping_weight"] for r in read_metrics(split / "metrics.csv")] == weights["held"]


def test_the_halfway_warning_names_the_scoreless_partners_and_is_silent_without_one():
    from agents.partner_pool import scoreless_warning

    text = scoreless_warning([1], names=["member0_u00001", "member1_u00001"], window=20, step=5_004_000,
                             total=10_008_000)
    assert "5,004,000 of 10,008,000" in text and "1 of 2 pool partners" in text and "member1_u00001" in text
    assert "member0_u00001" not in text
    assert scoreless_warning([], names=["a"], window=20, step=1, total=2) is None


def _tiny_args(out, *extra):
    return ["train", "mep", "--layout", "tiny", "--layout-grid", TINY_GRID, "--horizon", "30", "--num-envs", "4",
            "--num-steps", "20", "--steps", "160", "--epochs", "2", "--minibatches", "2", "--threads", "1",
            "--population", "3", "--seed", "5", "--no-progress", "--out", str(out), *extra]


def test_tiny_mep_run_trains_both_stages_into_a_policy_that_plays(tmp_path):
    assert main(_tiny_args(tmp_path / "run")) == 0
    run = tmp_path / "run"
    pool = sorted(p.name for p in (run / "pool").iterdir())
    # the initial weights, then 0.33 and 0.67 of 2 updates -> 1, and 1 -> 2
    assert pool == [f"member{k}_u{u:05d}.safetensors" for k in range(3) for u in (0, 1, 2)]
    population_rows = read_metrics(run / "population_metrics.csv")
    assert len(population_rows) == 2 and all(r["mep/entropy_bonus"] > 0 for r in population_rows)
    assert len(read_metrics(run / "metrics.csv")) == 2
    policy = agents.load_policy(run / "final.safetensors")
    assert policy.info.algorithm == "mep" and policy.info.extra["metrics"]["wall_hours"] > 0
    engine = Engine(TINY, horizon=30)
    sessions = [policy.session(layout=TINY, seat=s, seed=s) for s in (0, 1)]
    assert all(isinstance(s, PolicySession) for s in sessions)
    state, last = engine.reset(1), None
    for _ in range(35):  # across an episode boundary
        joint = np.array([[sessions[0].act(state, last), sessions[1].act(state, last)]])
        state, last = engine.step(state, joint).state, int(joint[0, 0])
    for member in (run / "pool").iterdir():  # the pool's snapshots are policies too
        assert agents.load_policy(member).info.algorithm == "mep"


def test_an_ego_that_cannot_score_is_warned_about_halfway_through_with_its_pool_partners_named(tmp_path, capsys):
    # A 10-step game cannot finish a soup (it cooks for 20), so every partner's games all return 0.
    args = _tiny_args(tmp_path / "run", "--horizon", "10", "--return-window", "2")
    assert main(args) == 0
    err = capsys.readouterr().err
    assert err.count("warning: the ego is at 80 of 160 steps") == 1  # at the first of 2 updates, once
    assert re.search(r"pool partners all returned 0 \(member\d_u\d{5}", err)  # the snapshots' names
    rows = read_metrics(tmp_path / "run" / "metrics.csv")
    assert [r["pool/scoreless_partners"] > 0 for r in rows] == [True, True]


def test_resumed_mep_run_equals_an_uninterrupted_one(tmp_path):
    config = MEPConfig(layout="tiny", layout_grid=TINY_GRID, horizon=30, num_envs=4, num_steps=20, total_steps=160,
                       epochs=2, minibatches=2, threads=1, population=2, seed=1)
    whole = train(config, out=tmp_path / "whole", progress=False)
    first = train(config, out=tmp_path / "split", progress=False, max_updates=1)  # stops inside stage 1
    assert not first.done and first.checkpoint is None
    second = train(config, out=tmp_path / "split", resume=True, progress=False, max_updates=2)  # inside stage 2
    assert not second.done and len(second.histories["population"]) == 1 and len(second.histories["ego"]) == 1
    resumed = train(config, out=tmp_path / "split", resume=True, progress=False)
    assert whole.done and resumed.done
    a, b = load_file(str(whole.checkpoint)), load_file(str(resumed.checkpoint))
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=1e-5, atol=1e-6)
    again = train(config, out=tmp_path / "split", resume=True, progress=False)  # a finished run resumes to nothing
    assert again.done and again.checkpoint == resumed.checkpoint and not again.histories["ego"]


def test_a_resume_that_changes_the_length_of_an_unfinished_stage_one_is_refused_and_stage_two_may(tmp_path, capsys):
    """Stage 1's snapshots sit at fractions of its planned length: a new one half-way would add snapshots at
    the new places beside the old ones, so the pool the ego trains against would be neither plan's."""
    run = tmp_path / "run"
    config = MEPConfig(layout="tiny", layout_grid=TINY_GRID, horizon=30, num_envs=4, num_steps=20, total_steps=240,
                       epochs=2, minibatches=2, threads=1, population=2, seed=1, ego_steps=80)
    train(config, out=run, progress=False, max_updates=1)  # stops inside stage 1
    assert main([*_tiny_args(run), "--resume", "--steps", "480"]) == 2
    assert "stage 1 is unfinished and places its snapshots for --total-steps 240" in capsys.readouterr().err
    assert json.loads((run / "config.json").read_text())["total_steps"] == 240  # nothing was changed
    assert train(config, out=run, resume=True, progress=False).done
    assert main([*_tiny_args(run), "--resume", "--steps", "480"]) == 0  # stage 1 done: the length is free


def test_ego_steps_set_the_egos_length_and_a_resume_trains_a_finished_ego_on_without_stage_one(tmp_path):
    # Members get 160 steps (2 updates) each; the ego gets 240 from the start, or 80 and then 160 more.
    assert main(_tiny_args(tmp_path / "long", "--ego-steps", "240")) == 0
    assert main(_tiny_args(tmp_path / "short", "--ego-steps", "80")) == 0
    short = tmp_path / "short"
    assert len(read_metrics(short / "population_metrics.csv")) == 2 and len(read_metrics(short / "metrics.csv")) == 1
    assert read_header(short / "final.safetensors").steps == 80

    assert main([*_tiny_args(short), "--resume", "--ego-steps", "240"]) == 0
    assert len(read_metrics(short / "population_metrics.csv")) == 2  # stage 1 was not trained again
    assert len(read_metrics(short / "metrics.csv")) == 3
    assert json.loads((short / "config.json").read_text())["ego_steps"] == 240
    assert read_header(short / "final.safetensors").steps == 240
    a, b = load_file(str(tmp_path / "long" / "final.safetensors")), load_file(str(short / "final.safetensors"))
    for key in a:  # trained on from its own state: the same ego as one given 240 steps from the start
        torch.testing.assert_close(a[key], b[key], rtol=1e-5, atol=1e-6)
    assert main([*_tiny_args(short), "--resume"]) == 0  # --ego-steps not given: the run keeps its 240
    assert len(read_metrics(short / "metrics.csv")) == 3


def test_an_archived_run_without_its_initial_snapshots_rebuilds_them_and_trains_the_same_ego(tmp_path):
    """The run_state archives leave out the initial weights (a function of the seed) and the ego checkpoints."""
    assert main(_tiny_args(tmp_path / "long", "--ego-steps", "240")) == 0
    assert main(_tiny_args(tmp_path / "short", "--ego-steps", "80")) == 0
    short = tmp_path / "short"
    initial = sorted((short / "pool").glob("*_u00000.safetensors"))
    originals = {p.name: load_file(str(p)) for p in initial}
    assert len(initial) == 3
    for path in [*initial, short / "final.safetensors", short / "checkpoint.safetensors"]:
        path.unlink()
    rng = torch.random.get_rng_state()
    rebuilt = restore_initial_snapshots(short, MEPConfig(**json.loads((short / "config.json").read_text())),
                                        pool_paths(short), population=3)
    assert sorted(rebuilt) == initial and torch.equal(rng, torch.random.get_rng_state())
    for path in initial:
        tensors = load_file(str(path))
        assert tensors.keys() == originals[path.name].keys()
        assert all(torch.equal(tensors[k], originals[path.name][k]) for k in tensors)
        assert read_header(path).steps == 0 and read_header(path).metrics == {"member": float(path.name[6])}
    for path in initial:  # and a resume rebuilds them itself
        path.unlink()
    assert main([*_tiny_args(short), "--resume", "--ego-steps", "240"]) == 0
    assert all(p.is_file() for p in initial)
    a, b = load_file(str(tmp_path / "long" / "final.safetensors")), load_file(str(short / "final.safetensors"))
    for key in a:  # the ego trained against the rebuilt pool is the one trained against the original
        torch.testing.assert_close(a[key], b[key], rtol=1e-5, atol=1e-6)


def test_a_mep_resume_keeps_every_setting_left_out(tmp_path):
    import warnings

    run = tmp_path / "run"
    assert main(_tiny_args(run, "--ego-steps", "80")) == 0
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the tiny layout, its grid, the population: the run's own
        assert main(["train", "mep", "--resume", "--ego-steps", "160", "--no-progress", "--out", str(run)]) == 0
    assert len(read_metrics(run / "metrics.csv")) == 2 and len(read_metrics(run / "population_metrics.csv")) == 2


def test_without_the_initial_weights_the_ego_trains_against_the_later_snapshots_only(tmp_path):
    from agents.mep import ego_pool

    run = tmp_path / "run"
    assert main(_tiny_args(run, "--no-pool-initial-weights")) == 0
    assert len(list((run / "pool").iterdir())) == 9  # stage 1 still saves every snapshot
    config = MEPConfig(population=3, pool_initial_weights=False)
    assert sorted(p.name for p in ego_pool(run, config)) == [
        f"member{k}_u{u:05d}.safetensors" for k in range(3) for u in (1, 2)]
    tracker = torch.load(run / "resume.pt", weights_only=True)["tracker"]
    assert tracker["returns"].shape[0] == 6 and int(tracker["count"].sum()) > 0  # the ego played 6 partners


def test_a_minimum_return_leaves_out_the_snapshots_of_members_that_had_not_learned_to_play(tmp_path):
    from agents.baselines import write_plain_checkpoint
    from agents.mep import POPULATION_FILE, ego_pool, snapshot_return
    from agents.population_loop import snapshot_path

    config = MEPConfig(layout="tiny", layout_grid=TINY_GRID, population=3)
    net = _constant_policy([1 / 6] * 6)
    learned = {0: 40.0, 1: 0.0, 2: 12.0}  # member 1 never scored, as member 4 on counter_circuit
    paths = []
    for update in (0, 5):
        for k in range(3):
            metrics = {"member": float(k)} if update == 0 else {
                "member": float(k), **{f"member{j}/sparse_return": learned[j] for j in range(3)}}
            paths.append(write_plain_checkpoint(snapshot_path(tmp_path, k, update), config=config, net=net,
                                                steps=update, metrics=metrics))
    (tmp_path / POPULATION_FILE).write_text(json.dumps(
        {"wall_s": 1.0, "snapshots": [str(p.relative_to(tmp_path)) for p in paths]}))

    assert [snapshot_return(p) for p in paths[3:]] == [40.0, 0.0, 12.0]
    assert ego_pool(tmp_path, config) == paths  # 0 keeps every snapshot, as MEP does
    # The bar applies to the trained snapshots; the initial weights follow pool_initial_weights alone.
    assert ego_pool(tmp_path, dataclasses.replace(config, pool_min_return=10)) == [*paths[:3], paths[3], paths[5]]
    assert ego_pool(tmp_path, dataclasses.replace(config, pool_min_return=40, pool_initial_weights=False)) == [
        paths[3]]
    with pytest.raises(ValueError, match="lower --pool-min-return"):
        ego_pool(tmp_path, dataclasses.replace(config, pool_min_return=41))


def test_the_precision_reaches_both_stages(tmp_path):
    import dataclasses

    config = MEPConfig(layout="tiny", layout_grid=TINY_GRID, horizon=30, num_envs=4, num_steps=20, total_steps=80,
                       epochs=2, minibatches=2, threads=1, population=2, seed=1)
    runs = {p: train(dataclasses.replace(config, precision=p), out=tmp_path / p, progress=False)
            for p in ("float32", "bfloat16")}
    assert all(r.done for r in runs.values())
    for name in ("pool/member0_u00001.safetensors", "final.safetensors"):  # stage 1, stage 2
        a, b = (load_file(str(tmp_path / p / name)) for p in runs)
        assert not torch.equal(a["policy.trunk.conv1.weight"], b["policy.trunk.conv1.weight"]), name
        torch.testing.assert_close(a["policy.trunk.conv1.weight"], b["policy.trunk.conv1.weight"], atol=0.01, rtol=0.0)


def test_sigterm_in_stage_one_saves_the_update_it_finished_and_does_not_start_stage_two(tmp_path):
    import os
    import signal
    import threading

    config = MEPConfig(layout="tiny", layout_grid=TINY_GRID, horizon=30, num_envs=4, num_steps=20,
                       total_steps=80 * 200, epochs=2, minibatches=2, threads=1, population=2, seed=1)
    timer = threading.Timer(1.5, lambda: os.kill(os.getpid(), signal.SIGTERM))
    timer.start()
    stopped = train(config, out=tmp_path / "run", progress=False)
    timer.join()
    saved = torch.load(tmp_path / "run" / "resume.pt", weights_only=True)
    logged = read_metrics(tmp_path / "run" / "population_metrics.csv")
    assert not stopped.done and not stopped.histories["ego"] and saved["stage"] == "population"
    assert 0 < saved["update"] == len(logged) < 200  # the last finished update is saved, none is lost
    resumed = train(config, out=tmp_path / "run", resume=True, progress=False, max_updates=1)
    assert len(resumed.histories["population"]) == 1
    assert len(read_metrics(tmp_path / "run" / "population_metrics.csv")) == len(logged) + 1


def test_a_second_mep_run_into_the_same_folder_is_refused(tmp_path, capsys):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "something").write_text("x")
    assert main(_tiny_args(tmp_path / "run")) == 2
    assert "already exists" in capsys.readouterr().err


def test_a_stopped_mep_run_ships_its_state_and_resumes_from_it_to_the_same_result(tmp_path):
    from agents.e3t import ship_run

    config = MEPConfig(layout="tiny", layout_grid=TINY_GRID, horizon=30, num_envs=4, num_steps=20, total_steps=160,
                       epochs=2, minibatches=2, threads=1, population=2, seed=1)
    whole = train(config, out=tmp_path / "whole", progress=False)
    train(config, out=tmp_path / "split", progress=False, max_updates=2)  # into stage 2: pool snapshots exist
    shipped = ship_run(tmp_path / "split", name="mep_tiny_s1", directory=tmp_path / "ckpt")
    assert shipped.name == "resume.pt"  # stage 2 has no checkpoint of the ego yet
    resumed = train(config, out=tmp_path / "ckpt" / "partial" / "mep_tiny_s1", resume=True, progress=False)
    a, b = load_file(str(whole.checkpoint)), load_file(str(resumed.checkpoint))
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=1e-5, atol=1e-6)


def test_a_run_from_another_runs_stage_one_trains_only_the_ego_and_refuses_other_stage_one_settings(tmp_path, capsys):
    source, copy = tmp_path / "source", tmp_path / "copy"
    assert main(_tiny_args(source)) == 0
    # Stopped after one ego update and resumed: stage 1 is never trained again.
    config = MEPConfig(layout="tiny", layout_grid=TINY_GRID, horizon=30, num_envs=4, num_steps=20, total_steps=160,
                       epochs=2, minibatches=2, threads=1, population=3, seed=5)
    first = train(config, out=copy, stage1_from=source, progress=False, max_updates=1)
    assert not first.done and not first.histories["population"] and len(first.histories["ego"]) == 1
    assert train(config, out=copy, resume=True, progress=False).done
    assert read_metrics(copy / "population_metrics.csv") == read_metrics(source / "population_metrics.csv")
    assert sorted(p.name for p in (copy / "pool").iterdir()) == sorted(p.name for p in (source / "pool").iterdir())
    # The same stage-2 settings give the same ego as the source run's.
    a, b = load_file(str(source / "final.safetensors")), load_file(str(copy / "final.safetensors"))
    for key in a:
        torch.testing.assert_close(a[key], b[key])
    # Stage-2 settings may differ; a stage-1 setting may not, and nothing is written then.
    assert main(_tiny_args(tmp_path / "other", "--stage1-from", str(source), "--alpha", "0")) == 0
    assert main(_tiny_args(tmp_path / "bad", "--stage1-from", str(source), "--entropy-coef", "0.5")) == 2
    assert "entropy_coef 0.01 (this run: 0.5)" in capsys.readouterr().err and not (tmp_path / "bad").exists()
    assert main(_tiny_args(tmp_path / "none", "--stage1-from", str(tmp_path / "other" / "pool"))) == 2


def test_a_run_state_archive_serves_as_the_stage_one_and_a_bad_one_is_named(tmp_path, capsys):
    import tarfile

    source = tmp_path / "source"
    assert main(_tiny_args(source)) == 0
    archive = tmp_path / "source.tar.gz"
    with tarfile.open(archive, "w:gz") as tar:  # as run_state/README.md packs them: no ego, no initial weights
        tar.add(source, arcname="source", filter=lambda info: None if info.name.endswith(
            ("final.safetensors", "checkpoint.safetensors", "_u00000.safetensors")) else info)
    assert main(_tiny_args(tmp_path / "copy", "--stage1-from", str(archive))) == 0
    a, b = load_file(str(source / "final.safetensors")), load_file(str(tmp_path / "copy" / "final.safetensors"))
    for key in a:  # the same ego as the source run's, from its archive
        torch.testing.assert_close(a[key], b[key])
    broken = tmp_path / "broken.tar.gz"
    broken.write_bytes(archive.read_bytes()[:200])
    capsys.readouterr()
    assert main(_tiny_args(tmp_path / "bad", "--stage1-from", str(broken))) == 2
    assert f"{broken}: cannot unpack the run archive" in capsys.readouterr().err and not (tmp_path / "bad").exists()
    assert main(_tiny_args(tmp_path / "bad", "--stage1-from", str(tmp_path / "missing.tar.gz"))) == 2
    assert "no such run folder or run archive" in capsys.readouterr().err


def test_an_ego_seed_and_shaping_horizon_vary_the_ego_on_another_runs_stage_one(tmp_path):
    source = tmp_path / "source"
    assert main(_tiny_args(source)) == 0
    runs = {name: tmp_path / name for name in ("seed5", "seed6", "horizon")}
    assert main(_tiny_args(runs["seed5"], "--stage1-from", str(source), "--ego-seed", "5")) == 0
    assert main(_tiny_args(runs["seed6"], "--stage1-from", str(source), "--ego-seed", "6")) == 0
    assert main(_tiny_args(runs["horizon"], "--stage1-from", str(source), "--ego-shaping-horizon", "160")) == 0
    ego = {name: load_file(str(run / "final.safetensors")) for name, run in {"source": source, **runs}.items()}
    for key in ego["source"]:  # the population's seed is the default ego seed
        torch.testing.assert_close(ego["seed5"][key], ego["source"][key])
    assert any(not torch.equal(ego["seed6"][key], ego["source"][key]) for key in ego["source"])
    # 2 updates of 80 steps: the weight at the first is 1, at the second 1 - 80 / horizon
    weights = {name: [r["charts/shaping_weight"] for r in read_metrics(run / "metrics.csv")]
               for name, run in {"source": source, "horizon": runs["horizon"]}.items()}
    assert weights["horizon"] == [1.0, 0.5]
    assert weights["source"] == [1.0, pytest.approx(1 - 80 / 2_500_000)]
    assert json.loads((runs["horizon"] / "config.json").read_text())["ego_shaping_horizon"] == 160
