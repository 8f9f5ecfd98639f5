import dataclasses
import json
import math

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from agents.e3t import (
    TrainConfig,
    algorithm_defaults,
    append_csv,
    held_random_actions,
    mixture_probs,
    random_partner_input,
    read_metrics,
    train,
)
from agents.e3t_policy import E3TPolicy
from agents.networks import NetworkConfig, PartnerPredictor, PolicyNet
from agents.overcooked import Engine, LosslessEncoder, parse_grid
from agents.ppo import categorical_sample
from agents.run_folder import RunFolderError
from tests.agents.conftest import TINY_GRID


def test_mixture_partner_mixes_uniform_with_the_partner_network():
    logits = torch.tensor([[2.0, 0.0, -1.0, 0.5, 0.0, 1.0]])
    pi = torch.softmax(logits, dim=1)
    torch.testing.assert_close(mixture_probs(logits, eps=0.5), 0.5 / 6 + 0.5 * pi)
    torch.testing.assert_close(mixture_probs(logits, eps=0.0), pi)
    torch.testing.assert_close(mixture_probs(logits, eps=1.0), torch.full((1, 6), 1 / 6))


def test_mixture_partner_samples_follow_its_distribution():
    logits = torch.tensor([[4.0, 0.0, 0.0, 0.0, 0.0, 0.0]]).expand(60_000, 6)
    probs = mixture_probs(logits, eps=0.5)
    actions = categorical_sample(probs, generator=torch.Generator().manual_seed(1))
    freq = torch.bincount(actions, minlength=6).float() / len(actions)
    torch.testing.assert_close(freq, probs[0], atol=0.01, rtol=0.0)
    assert freq[1:].min() > 0.05  # the uniform half keeps every action alive


def test_a_holding_partner_repeats_one_random_action_per_stretch_and_keeps_eps_random_steps():
    n, steps, eps, hold = 2_000, 200, 0.5, 4.0
    network = torch.zeros((n, 6))
    network[:, 0] = 1.0  # the network always plays action 0
    held = torch.full((n,), -1, dtype=torch.long)
    gen = torch.Generator().manual_seed(3)
    actions, stretches = [], []
    for _ in range(steps):
        actions.append(held_random_actions(network, held, eps=eps, hold=hold, generator=gen))
        stretches.append(held.clone())
    action, stretch = torch.stack(actions), torch.stack(stretches)
    random = stretch >= 0
    assert random[20:].float().mean() == pytest.approx(eps, abs=0.02)  # after the warm-up from "all network"
    assert (action[random] == stretch[random]).all() and (action[~random] == 0).all()
    assert torch.bincount(action[random], minlength=6).float().div(int(random.sum())).min() > 0.15
    # A stretch ends with probability 1 / hold; the next one differs unless it is the same random action.
    differs = (1 - eps) * eps + eps * ((1 - eps) + eps * 5 / 6)
    changes = (stretch[21:] != stretch[20:-1]).float().mean()
    assert changes == pytest.approx(differs / hold, abs=0.01)


def test_a_holding_partners_random_stretch_ends_with_its_game(tmp_path):
    """Rollouts are one game long here, so every game ends as the update does: the saved stretches must
    all be back on the network, not a random action carried into the next game."""
    run = tmp_path / "run"
    train(_tiny_config(random_hold=8.0, eps=0.9, horizon=20, num_envs=16, total_steps=320), out=run, progress=False)
    held = torch.load(run / "resume.pt", weights_only=True)["held"]
    assert held.shape == (16,) and (held == -1).all()


def test_partner_copy_reads_fresh_random_distributions():
    gen = torch.Generator().manual_seed(0)
    a, b = random_partner_input(4, generator=gen), random_partner_input(4, generator=gen)
    torch.testing.assert_close(a.sum(dim=1), torch.ones(4))
    assert (a > 0).all() and not torch.allclose(a, b)


def _tiny_config(**overrides) -> TrainConfig:
    base = dict(layout="tiny", layout_grid=TINY_GRID, horizon=30, num_envs=4, num_steps=20, total_steps=240,
                epochs=2, minibatches=2, pred_epochs=2, pred_minibatches=2, threads=1, seed=7)
    return TrainConfig(**{**base, **overrides})


def test_a_second_run_into_the_same_folder_is_refused(tmp_path):
    config = _tiny_config(total_steps=80)
    train(config, out=tmp_path / "run", progress=False)
    with pytest.raises(RunFolderError, match="already exists"):
        train(config, out=tmp_path / "run", progress=False)


@pytest.mark.parametrize("algorithm", ["e3t", "sp", "mep", "fcp", "pbt"])
def test_a_mistyped_layout_or_precision_is_an_error_line_and_leaves_no_folder_behind(tmp_path, capsys, algorithm):
    """Otherwise the corrected command would be refused: 'already exists; pass --resume'."""
    from agents.__main__ import main

    run = tmp_path / "run"
    assert main(["train", algorithm, "--layout", "cramped_rom", "--no-progress", "--out", str(run)]) == 2
    assert "error: unknown layout 'cramped_rom'; known layouts: asymmetric_advantages" in capsys.readouterr().err
    assert main(["train", algorithm, "--precision", "fp16", "--no-progress", "--out", str(run)]) == 2
    assert "error: precision must be one of float32, bfloat16, auto, got 'fp16'" in capsys.readouterr().err
    assert not run.exists()


def test_resume_of_an_empty_folder_is_refused(tmp_path):
    with pytest.raises(RunFolderError, match="resume"):
        train(_tiny_config(), out=tmp_path / "nothing", resume=True, progress=False)


@pytest.mark.parametrize(("algorithm", "changes"), [("e3t", {}), ("sp", {}), ("e3t", {"random_hold": 8.0})])
def test_resumed_run_equals_an_uninterrupted_run(tmp_path, algorithm, changes):
    # 3 updates of 20 steps with 30-step episodes: the stop falls inside an episode, so the
    # partner history, the holding partner's stretches and the engine state must survive the resume too.
    config = _tiny_config(**algorithm_defaults(algorithm), **changes)
    whole = train(config, out=tmp_path / "whole", progress=False)
    train(config, out=tmp_path / "split", progress=False, max_updates=1)
    resumed = train(config, out=tmp_path / "split", resume=True, progress=False)
    assert resumed.metrics["step"] == whole.metrics["step"] == 240
    a = load_file(str(tmp_path / "whole" / "final.safetensors"))
    b = load_file(str(tmp_path / "split" / "final.safetensors"))
    assert a.keys() == b.keys() and any(k.startswith("predictor.") for k in a) == (algorithm == "e3t")
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=1e-5, atol=1e-6)
    rows_a = read_metrics(tmp_path / "whole" / "metrics.csv")
    rows_b = read_metrics(tmp_path / "split" / "metrics.csv")
    assert len(rows_a) == len(rows_b) == 3
    for ra, rb in zip(rows_a, rows_b, strict=True):
        for key in ("charts/sparse_return", "losses/value_loss", "coord/partner_pred_accuracy"):
            assert (math.isnan(ra[key]) and math.isnan(rb[key])) or ra[key] == pytest.approx(rb[key], rel=1e-5)


def test_a_run_may_change_its_precision_on_resume_and_a_bad_one_is_refused_before_the_folder(tmp_path):
    config = _tiny_config(total_steps=160, precision="bfloat16")
    train(config, out=tmp_path / "run", progress=False, max_updates=1)
    resumed = train(dataclasses.replace(config, precision="float32"), out=tmp_path / "run", resume=True,
                    progress=False)
    assert resumed.metrics["step"] == 160 and math.isfinite(resumed.metrics["losses/value_loss"])
    assert read_metrics(tmp_path / "run" / "metrics.csv")[-1]["step"] == 160
    with pytest.raises(ValueError, match="precision must be one of float32, bfloat16"):
        train(_tiny_config(precision="half"), out=tmp_path / "bad", progress=False)
    assert not (tmp_path / "bad").exists()


def test_training_writes_metrics_curves_and_a_loadable_checkpoint(tmp_path):
    import agents

    result = train(_tiny_config(total_steps=160), out=tmp_path / "run", progress=False)
    for name in ("config.json", "metrics.csv", "resume.pt", "checkpoint.safetensors", "final.safetensors",
                 "curves.png"):
        assert (tmp_path / "run" / name).is_file(), name
    rows = read_metrics(tmp_path / "run" / "metrics.csv")
    assert [r["step"] for r in rows] == [80, 160]
    assert 0.0 <= rows[-1]["coord/partner_pred_accuracy"] <= 1.0
    # eps 0.5: the uniform half alone guarantees 1/12 per action, so the best possible accuracy is above 1/6
    assert 1 / 6 < rows[-1]["coord/partner_pred_ceiling"] <= 0.5 / 6 + 0.5
    policy = agents.load_policy(result.checkpoint)
    assert isinstance(policy, E3TPolicy) and policy.predictor is not None
    assert policy.info.algorithm == "e3t"


def test_a_fully_uniform_partner_caps_prediction_accuracy_at_one_sixth(tmp_path):
    train(_tiny_config(total_steps=80, eps=1.0), out=tmp_path / "run", progress=False)
    assert read_metrics(tmp_path / "run" / "metrics.csv")[-1]["coord/partner_pred_ceiling"] == pytest.approx(1 / 6)


def test_metrics_of_a_run_resumed_by_a_version_with_more_columns_stay_aligned(tmp_path):
    path = tmp_path / "metrics.csv"
    path.write_text("step,charts/sparse_return\n12000.0,3.0\n")
    append_csv(path, {"step": 24000.0, "charts/sparse_return": 5.0, "coord/partner_pred_ceiling": 0.4})
    rows = read_metrics(path)
    assert [r["step"] for r in rows] == [12000.0, 24000.0]
    assert rows[1]["coord/partner_pred_ceiling"] == 0.4 and math.isnan(rows[0]["coord/partner_pred_ceiling"])
    append_csv(path, {"step": 36000.0, "charts/sparse_return": 7.0, "coord/partner_pred_ceiling": 0.5})
    assert [r["charts/sparse_return"] for r in read_metrics(path)] == [3.0, 5.0, 7.0]


def _session_policy() -> E3TPolicy:
    layout = parse_grid(TINY_GRID.split("/"), name="tiny")
    config = NetworkConfig(in_channels=26, height=layout.height, width=layout.width)
    torch.manual_seed(0)
    return E3TPolicy(policy_net=PolicyNet(config), predictor=PartnerPredictor(config), layout=layout)


def test_session_predicts_from_the_history_padded_at_episode_start_and_cleared_at_a_reset():
    # The session keeps pair embeddings, not views; it must predict what the predictor predicts from
    # the explicit history: the episode's last k (own view, partner action) pairs, -1 = padding.
    policy = _session_policy()
    engine = Engine(policy.layout, horizon=4)
    encoder = LosslessEncoder(Engine(policy.layout, horizon=policy.horizon))  # the views the policy sees
    session = policy.session(layout=policy.layout, seat=1, seed=0)
    state = engine.reset(1)
    partner, episode = None, []  # this episode's (view, partner action) pairs
    seen_acts = []
    for step in range(7):
        obs = encoder.encode(state)[:, 1]
        if int(state.timestep[0]) == 0:
            episode = []
        hist_act = np.full((1, 5), -1)
        hist_obs = np.zeros((1, 5, *obs.shape[1:]), dtype=np.float32)
        for slot, (view, act) in zip(range(5 - len(episode[-5:]), 5), episode[-5:], strict=True):
            hist_obs[0, slot], hist_act[0, slot] = view, act
        seen_acts.append(hist_act[0].tolist())
        action = session.act(state, partner)
        torch.testing.assert_close(session.last_prediction, policy.predict_partner(obs, hist_obs, hist_act),
                                   rtol=1e-5, atol=1e-6)
        partner = step % 6  # the partner's (seat 0) action this step
        episode.append((obs[0], partner))
        state = engine.step(state, np.array([[partner, action]])).state
    assert seen_acts[0] == [-1, -1, -1, -1, -1] and seen_acts[1] == [-1, -1, -1, -1, 0]
    assert seen_acts[3] == [-1, -1, 0, 1, 2]
    assert seen_acts[4] == [-1] * 5  # the engine reset after 4 steps: nothing of the last episode remains
    assert seen_acts[6] == [-1, -1, -1, 4, 5]


def test_batched_play_equals_one_session_per_game():
    policy = _session_policy()
    policy.deterministic = True
    engine = Engine(policy.layout, horizon=6)
    batched = policy.batched_session(layout=policy.layout, seat=0, batch_size=3, seed=0)
    sessions = [policy.session(layout=policy.layout, seat=0, seed=0) for _ in range(3)]
    state = engine.reset(3)
    rng = np.random.default_rng(0)
    last = np.full(3, -1)
    for _ in range(9):
        actions = batched.act_batch(state, last)
        for i, session in enumerate(sessions):
            assert session.act(state.index(i), None if last[i] < 0 else int(last[i])) == actions[i]
            np.testing.assert_allclose(session.last_prediction[0].numpy(), batched.partner_prediction[i],
                                       rtol=1e-5, atol=1e-6)
        last = rng.integers(0, 6, size=3)
        state = engine.step(state, np.stack([actions, last], axis=1)).state


def test_act_many_equals_each_session_acting_alone():
    # Three games of one policy at different points (one restarts mid-way), sampled: one forward pass
    # for all of them must give each game exactly the actions and predictions it gets on its own.
    policy = _session_policy()
    engine = Engine(policy.layout, horizon=5)
    alone = [policy.session(layout=policy.layout, seat=1, seed=s) for s in (1, 2, 3)]
    together = [policy.session(layout=policy.layout, seat=1, seed=s) for s in (1, 2, 3)]
    states = [engine.reset(1) for _ in range(3)]
    for _ in range(2):  # game 0 starts two steps ahead of the others
        states[0] = engine.step(states[0], np.array([[0, 4]])).state
    last: list[int | None] = [None, None, None]
    rng = np.random.default_rng(0)
    for _ in range(8):
        batched = policy.act_many(together, states, last)
        for i in range(3):
            assert alone[i].act(states[i], last[i]) == batched[i]
            torch.testing.assert_close(together[i].last_prediction, alone[i].last_prediction, rtol=1e-5, atol=1e-6)
        partner = [int(a) for a in rng.integers(0, 6, size=3)]
        states = [engine.step(st, np.array([[p, a]])).state
                  for st, p, a in zip(states, partner, batched, strict=True)]
        last = list(partner)
    with pytest.raises(ValueError, match="sessions of this policy"):
        _session_policy().act_many(together, states, last)


def test_session_refuses_another_layout():
    policy = _session_policy()
    other = parse_grid(["XXPXX", "O  2O", "X1  X", "XDXSX"], name="other")
    with pytest.raises(ValueError, match="trained on layout"):
        policy.session(layout=other, seat=0)


def test_sp_defaults_turn_off_the_mixture_and_the_module():
    config = dataclasses.replace(TrainConfig(), **algorithm_defaults("sp"))
    assert (config.eps, config.use_predictor, config.partner_tau) == (0.0, False, 1.0)
    with pytest.raises(ValueError, match="unknown algorithm"):
        algorithm_defaults("ppo")


def test_resume_after_a_kill_between_checkpoints_logs_each_update_once(tmp_path):
    import shutil

    config = _tiny_config()
    run = tmp_path / "run"
    train(config, out=run, progress=False, max_updates=1)
    shutil.copy(run / "resume.pt", tmp_path / "resume_after_1.pt")
    train(config, out=run, resume=True, progress=False, max_updates=1)  # update 2 is logged ...
    shutil.copy(tmp_path / "resume_after_1.pt", run / "resume.pt")  # ... but the process dies before saving it
    train(config, out=run, resume=True, progress=False)
    assert [r["update"] for r in read_metrics(run / "metrics.csv")] == [1, 2, 3]


def test_shipping_records_the_checkpoint_in_the_manifest(tmp_path):
    import json

    from agents.checkpoint import file_sha256
    from agents.e3t import ship_run

    train(_tiny_config(total_steps=80), out=tmp_path / "done", progress=False)
    train(_tiny_config(), out=tmp_path / "half", progress=False, max_updates=1)
    shipped = ship_run(tmp_path / "done", name="e3t_tiny_s7", directory=tmp_path / "ckpt")
    partial = ship_run(tmp_path / "half", name="e3t_tiny_s7_partial", directory=tmp_path / "ckpt")
    assert shipped == tmp_path / "ckpt" / "e3t_tiny_s7.safetensors"
    assert (partial.parent / "resume.pt").is_file()
    models = {m["name"]: m for m in json.loads((tmp_path / "ckpt" / "manifest.json").read_text())["models"]}
    assert models["e3t_tiny_s7"]["sha256"] == file_sha256(shipped) and models["e3t_tiny_s7"]["finished"]
    assert models["e3t_tiny_s7"]["steps"] == 80 and not models["e3t_tiny_s7_partial"]["finished"]
    assert [r["step"] for r in read_metrics(tmp_path / "ckpt" / "metrics" / "e3t_tiny_s7.csv")] == [80]


def test_shipping_a_finished_run_retires_its_partial_state(tmp_path):
    from agents.e3t import ship_run

    train(_tiny_config(), out=tmp_path / "run", progress=False, max_updates=1)
    ship_run(tmp_path / "run", name="e3t_tiny_s7", directory=tmp_path / "ckpt")
    assert (tmp_path / "ckpt" / "partial" / "e3t_tiny_s7" / "resume.pt").is_file()
    in_place = tmp_path / "ckpt" / "partial" / "e3t_tiny_s7"
    ship_run(in_place, name="e3t_tiny_s7", directory=tmp_path / "ckpt")  # shipping a run onto itself keeps it
    assert (in_place / "resume.pt").is_file()
    train(_tiny_config(), out=tmp_path / "run", resume=True, progress=False)
    ship_run(tmp_path / "run", name="e3t_tiny_s7", directory=tmp_path / "ckpt")
    assert (tmp_path / "ckpt" / "e3t_tiny_s7.safetensors").is_file()
    assert not (tmp_path / "ckpt" / "partial" / "e3t_tiny_s7").exists()


def test_adopting_copies_an_experiments_agent_and_its_entry_and_keeps_the_others(tmp_path):
    import json

    from agents.checkpoint import file_sha256
    from agents.e3t import adopt_agents, ship_run

    train(_tiny_config(total_steps=80), out=tmp_path / "old", progress=False)
    train(_tiny_config(total_steps=80, seed=8), out=tmp_path / "new", progress=False)
    ship_run(tmp_path / "old", name="e3t_tiny_s7", directory=tmp_path / "ckpt")
    ship_run(tmp_path / "old", name="e3t_other_s0", directory=tmp_path / "ckpt")
    ship_run(tmp_path / "new", name="e3t_tiny_s7", directory=tmp_path / "exp")
    (dest,) = adopt_agents(tmp_path / "exp", ["e3t_tiny_s7"], directory=tmp_path / "ckpt")
    assert dest == tmp_path / "ckpt" / "e3t_tiny_s7.safetensors"
    assert file_sha256(dest) == file_sha256(tmp_path / "exp" / "e3t_tiny_s7.safetensors")
    assert file_sha256(dest) != file_sha256(tmp_path / "ckpt" / "e3t_other_s0.safetensors")
    models = {m["name"]: m for m in json.loads((tmp_path / "ckpt" / "manifest.json").read_text())["models"]}
    assert set(models) == {"e3t_tiny_s7", "e3t_other_s0"}
    assert models["e3t_tiny_s7"]["sha256"] == file_sha256(dest) and models["e3t_tiny_s7"]["seed"] == 8
    assert models["e3t_tiny_s7"]["file"] == "e3t_tiny_s7.safetensors"
    assert models["e3t_tiny_s7"]["adopted_from"] == "../exp"
    assert (tmp_path / "ckpt" / "metrics" / "e3t_tiny_s7.csv").read_bytes() == \
        (tmp_path / "exp" / "metrics" / "e3t_tiny_s7.csv").read_bytes()


def test_adopting_refuses_a_bad_name_or_file_before_copying_anything(tmp_path):
    from agents.checkpoint import file_sha256
    from agents.e3t import adopt_agents, ship_run

    train(_tiny_config(total_steps=80), out=tmp_path / "run", progress=False)
    train(_tiny_config(), out=tmp_path / "half", progress=False, max_updates=1)
    for name in ("e3t_a_s0", "e3t_b_s0"):
        ship_run(tmp_path / "run", name=name, directory=tmp_path / "exp")
    ship_run(tmp_path / "half", name="e3t_half_s0", directory=tmp_path / "exp", partial=tmp_path / "exp" / "partial")
    with pytest.raises(ValueError, match="has no agent 'e3t_c_s0'; it lists: e3t_a_s0, e3t_b_s0"):
        adopt_agents(tmp_path / "exp", ["e3t_a_s0", "e3t_c_s0"], directory=tmp_path / "ckpt")
    with pytest.raises(ValueError, match="e3t_half_s0 .* is not finished"):
        adopt_agents(tmp_path / "exp", ["e3t_half_s0"], directory=tmp_path / "ckpt")
    with open(tmp_path / "exp" / "e3t_b_s0.safetensors", "ab") as f:
        f.write(b"x")
    with pytest.raises(ValueError, match="e3t_b_s0.safetensors does not match the sha256"):
        adopt_agents(tmp_path / "exp", ["e3t_a_s0", "e3t_b_s0"], directory=tmp_path / "ckpt")
    with pytest.raises(FileNotFoundError, match="has no manifest.json"):
        adopt_agents(tmp_path / "run", ["e3t_a_s0"], directory=tmp_path / "ckpt")
    assert not (tmp_path / "ckpt").exists()
    adopt_agents(tmp_path / "exp", ["e3t_a_s0"], directory=tmp_path / "ckpt")
    adopted = tmp_path / "ckpt" / "e3t_a_s0.safetensors"
    assert file_sha256(adopted) == file_sha256(tmp_path / "run" / "final.safetensors")


def test_adopting_with_keep_replaced_first_keeps_the_agents_it_replaces_and_never_overwrites_them(tmp_path, capsys):
    from agents.__main__ import main
    from agents.checkpoint import file_sha256
    from agents.e3t import adopt_agents, ship_run

    train(_tiny_config(total_steps=80), out=tmp_path / "old", progress=False)
    train(_tiny_config(total_steps=80, seed=8), out=tmp_path / "new", progress=False)
    for name in ("e3t_tiny_s7", "e3t_other_s0"):
        ship_run(tmp_path / "old", name=name, directory=tmp_path / "ckpt")
    ship_run(tmp_path / "new", name="e3t_tiny_s7", directory=tmp_path / "exp")
    ship_run(tmp_path / "new", name="e3t_fresh_s0", directory=tmp_path / "exp")  # replaces nothing
    old_sha = file_sha256(tmp_path / "ckpt" / "e3t_tiny_s7.safetensors")
    (old_entry,) = [m for m in json.loads((tmp_path / "ckpt" / "manifest.json").read_text())["models"]
                    if m["name"] == "e3t_tiny_s7"]
    old_curves = (tmp_path / "ckpt" / "metrics" / "e3t_tiny_s7.csv").read_bytes()

    keep = tmp_path / "keep"
    assert main(["adopt", str(tmp_path / "exp"), "e3t_tiny_s7", "e3t_fresh_s0", "--into", str(tmp_path / "ckpt"),
                 "--keep-replaced", str(keep)]) == 0
    assert f"(the agent it replaced is kept in {keep / 'e3t_tiny_s7.safetensors'})" in capsys.readouterr().out
    assert file_sha256(keep / "e3t_tiny_s7.safetensors") == old_sha
    assert (keep / "metrics" / "e3t_tiny_s7.csv").read_bytes() == old_curves
    assert json.loads((keep / "manifest.json").read_text())["models"] == [old_entry]  # only what was replaced
    assert file_sha256(tmp_path / "ckpt" / "e3t_tiny_s7.safetensors") == \
        file_sha256(tmp_path / "exp" / "e3t_tiny_s7.safetensors") != old_sha

    # A second adoption into the same archive would overwrite what it keeps: refused before any copy.
    ship_run(tmp_path / "old", name="e3t_tiny_s7", directory=tmp_path / "exp2")
    adopted_sha = file_sha256(tmp_path / "ckpt" / "e3t_tiny_s7.safetensors")
    with pytest.raises(ValueError, match="already keeps an agent 'e3t_tiny_s7'"):
        adopt_agents(tmp_path / "exp2", ["e3t_tiny_s7"], directory=tmp_path / "ckpt", keep_replaced=keep)
    assert file_sha256(tmp_path / "ckpt" / "e3t_tiny_s7.safetensors") == adopted_sha
    assert file_sha256(keep / "e3t_tiny_s7.safetensors") == old_sha
    with pytest.raises(ValueError, match="a folder other than"):
        adopt_agents(tmp_path / "exp2", ["e3t_tiny_s7"], directory=tmp_path / "ckpt", keep_replaced=tmp_path / "ckpt")


def test_adopting_with_retire_keeps_the_superseded_agents_then_removes_them_and_refuses_bad_retires(tmp_path, capsys):
    """A change of eps renames the agents: the new ones are adopted, the old names leave the study."""
    from agents.__main__ import main
    from agents.checkpoint import file_sha256
    from agents.e3t import adopt_agents, manifest_entries, ship_run

    train(_tiny_config(total_steps=80), out=tmp_path / "old", progress=False)
    train(_tiny_config(total_steps=80, seed=8), out=tmp_path / "new", progress=False)
    ckpt, keep = tmp_path / "ckpt", tmp_path / "keep"
    for name in ("e3t_tiny_eps0_s0", "e3t_other_s0"):
        ship_run(tmp_path / "old", name=name, directory=ckpt)
    ship_run(tmp_path / "new", name="e3t_tiny_eps0.25_s0", directory=tmp_path / "exp")
    old_sha = file_sha256(ckpt / "e3t_tiny_eps0_s0.safetensors")
    old_entry = manifest_entries(ckpt)["e3t_tiny_eps0_s0"]
    before = (ckpt / "manifest.json").read_text()

    with pytest.raises(ValueError, match="needs --keep-replaced"):
        adopt_agents(tmp_path / "exp", ["e3t_tiny_eps0.25_s0"], directory=ckpt, retire=["e3t_tiny_eps0_s0"])
    with pytest.raises(ValueError, match="no agent 'e3t_nope_s0' to retire; it lists: e3t_other_s0, e3t_tiny_eps0_s0"):
        adopt_agents(tmp_path / "exp", ["e3t_tiny_eps0.25_s0"], directory=ckpt, keep_replaced=keep,
                     retire=["e3t_nope_s0"])
    with pytest.raises(ValueError, match="both adopted and retired"):
        adopt_agents(tmp_path / "exp", ["e3t_tiny_eps0.25_s0"], directory=ckpt, keep_replaced=keep,
                     retire=["e3t_tiny_eps0.25_s0"])
    assert (ckpt / "manifest.json").read_text() == before and not keep.exists()  # refused before any copy

    assert main(["adopt", str(tmp_path / "exp"), "e3t_tiny_eps0.25_s0", "--into", str(ckpt),
                 "--keep-replaced", str(keep), "--retire", "e3t_tiny_eps0_s0"]) == 0
    assert f"retired e3t_tiny_eps0_s0 (kept in {keep / 'e3t_tiny_eps0_s0.safetensors'})" in capsys.readouterr().out
    assert set(manifest_entries(ckpt)) == {"e3t_tiny_eps0.25_s0", "e3t_other_s0"}
    assert not (ckpt / "e3t_tiny_eps0_s0.safetensors").exists()
    assert not (ckpt / "metrics" / "e3t_tiny_eps0_s0.csv").exists()
    assert manifest_entries(keep) == {"e3t_tiny_eps0_s0": old_entry}
    assert file_sha256(keep / "e3t_tiny_eps0_s0.safetensors") == old_sha
    assert (keep / "metrics" / "e3t_tiny_eps0_s0.csv").is_file()


def test_a_stopped_retrain_ships_its_state_but_the_manifest_keeps_the_agent_in_use(tmp_path):
    import json

    from agents.e3t import ship_run

    train(_tiny_config(total_steps=80), out=tmp_path / "old", progress=False)
    ship_run(tmp_path / "old", name="e3t_tiny_s7", directory=tmp_path / "ckpt")
    before = (tmp_path / "ckpt" / "manifest.json").read_text()
    train(_tiny_config(), out=tmp_path / "retrain", progress=False, max_updates=1)
    ship_run(tmp_path / "retrain", name="e3t_tiny_s7", directory=tmp_path / "ckpt")
    assert (tmp_path / "ckpt" / "partial" / "e3t_tiny_s7" / "resume.pt").is_file()
    assert (tmp_path / "ckpt" / "manifest.json").read_text() == before
    train(_tiny_config(), out=tmp_path / "retrain", resume=True, progress=False)
    ship_run(tmp_path / "retrain", name="e3t_tiny_s7", directory=tmp_path / "ckpt")  # finished: replaces the old one
    (model,) = json.loads((tmp_path / "ckpt" / "manifest.json").read_text())["models"]
    assert model["finished"] and model["steps"] == _tiny_config().total_steps
    assert not (tmp_path / "ckpt" / "partial" / "e3t_tiny_s7").exists()


def test_sigterm_finishes_the_update_and_leaves_a_resumable_run(tmp_path):
    import os
    import signal
    import threading

    config = _tiny_config(total_steps=80 * 50)
    run = tmp_path / "run"
    timer = threading.Timer(1.5, lambda: os.kill(os.getpid(), signal.SIGTERM))
    timer.start()
    stopped = train(config, out=run, progress=False)
    timer.join()
    assert 0 < stopped.metrics["update"] < 50 and not (run / "final.safetensors").exists()
    steps = int(stopped.metrics["step"])
    done = train(dataclasses.replace(config, total_steps=steps), out=run, resume=True, progress=False)
    assert (run / "final.safetensors").is_file() and done.metrics["step"] == steps


def test_the_entropy_coefficient_anneals_linearly_to_zero_when_asked(tmp_path):
    train(_tiny_config(ent_anneal_steps=240), out=tmp_path / "anneal", progress=False)
    train(_tiny_config(), out=tmp_path / "constant", progress=False)
    annealed = [r["charts/ent_coef"] for r in read_metrics(tmp_path / "anneal" / "metrics.csv")]
    assert annealed == pytest.approx([0.01, 0.01 * 2 / 3, 0.01 / 3])  # at steps 0, 80, 160 of 240
    assert [r["charts/ent_coef"] for r in read_metrics(tmp_path / "constant" / "metrics.csv")] == [0.01] * 3


@pytest.mark.parametrize("algorithm", ["sp", "mep"])
def test_a_resume_keeps_the_runs_precision_and_length_unless_the_command_line_gives_them(tmp_path, algorithm):
    import json

    from agents.__main__ import main

    out = tmp_path / "run"
    common = ["train", algorithm, "--layout", "tiny", "--layout-grid", TINY_GRID, "--horizon", "30", "--num-envs",
              "4", "--num-steps", "20", "--epochs", "1", "--minibatches", "2", "--no-progress"]
    if algorithm == "mep":
        common += ["--population", "2"]
    argv = [*common, "--out", str(out)]
    assert main([*argv, "--steps", "80", "--precision", "bfloat16", "--checkpoint-minutes", "2"]) == 0

    def saved() -> dict:
        return json.loads((out / "config.json").read_text())

    assert main([*argv, "--resume", "--steps", "160"]) == 0  # longer; precision not given
    assert (saved()["total_steps"], saved()["precision"], saved()["checkpoint_minutes"]) == (160, "bfloat16", 2.0)
    assert main([*argv, "--resume", "--precision", "float32"]) == 0  # length not given: stays 160
    assert (saved()["total_steps"], saved()["precision"]) == (160, "float32")
    fresh = tmp_path / "fresh"  # a new run without the options gets the defaults
    assert main([*common, "--out", str(fresh), "--steps", "80"]) == 0
    config = json.loads((fresh / "config.json").read_text())
    assert (config["precision"], config["checkpoint_minutes"]) == ("float32", 5.0)


@pytest.mark.parametrize("algorithm", ["e3t", "sp"])
def test_a_resume_keeps_every_setting_left_out_and_warns_only_about_a_given_one_that_cannot_change(
        tmp_path, algorithm):
    import warnings

    from agents.__main__ import main

    run = tmp_path / "run"
    assert main(["train", algorithm, "--layout", "tiny", "--layout-grid", TINY_GRID, "--horizon", "30",
                 "--num-envs", "4", "--num-steps", "20", "--steps", "80", "--epochs", "2", "--minibatches", "2",
                 "--pred-epochs", "2", "--pred-minibatches", "2", "--seed", "7", "--no-progress",
                 "--out", str(run)]) == 0
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # layout, seed, sizes left out: the run's own, so nothing to warn about
        assert main(["train", algorithm, "--resume", "--steps", "160", "--no-progress", "--out", str(run)]) == 0
    saved = json.loads((run / "config.json").read_text())
    assert (saved["layout"], saved["num_envs"], saved["total_steps"], saved["algorithm"]) == ("tiny", 4, 160, algorithm)
    assert saved["eps"] == (0.5 if algorithm == "e3t" else 0.0)  # the algorithm's own default
    with pytest.warns(UserWarning, match=r"ignoring the new values of \['seed'\]"):
        assert main(["train", algorithm, "--resume", "--seed", "8", "--no-progress", "--out", str(run)]) == 0
