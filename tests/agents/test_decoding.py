"""Sampled against most likely actions: the greedy copy, its cache identity, the comparison and the command."""

from __future__ import annotations

import argparse
import types

import numpy as np
import pandas as pd
import pytest
import torch

from agents.decoding import add_arguments, compare, greedy, run
from agents.e3t_policy import E3TPolicy
from agents.eval_cache import contestant_identity
from agents.evaluate import Contestant
from agents.networks import NetworkConfig, PartnerPredictor, PolicyNet
from agents.overcooked.encoding import LOSSLESS_CHANNELS
from agents.overcooked.engine import Engine
from agents.play import open_batched_session, play_games
from tests.agents.test_evaluate import COOK_CYCLE, TINY, CyclePolicy, Recording


def _untrained_e3t() -> Contestant:
    torch.manual_seed(0)
    config = NetworkConfig(in_channels=LOSSLESS_CHANNELS, height=TINY.height, width=TINY.width)
    policy = E3TPolicy(policy_net=PolicyNet(config), predictor=PartnerPredictor(config), layout=TINY)
    return Contestant(name="e3t", method="e3t", layout="tiny", policy=policy)


def _actions(contestant: Contestant, *, games: int = 4, steps: int = 20) -> np.ndarray:
    """(steps, games) actions of the contestant in seat 1 beside a fixed cook cycle, one seed per call."""
    engine = Engine(TINY, horizon=steps, auto_reset=False)
    agent = Recording(open_batched_session(contestant.policy, layout=TINY, seat=1, batch_size=games, seed=3))
    cook = open_batched_session(CyclePolicy(COOK_CYCLE), layout=TINY, seat=0, batch_size=games, seed=0)
    play_games(engine, (cook, agent), games)
    return np.stack(agent.actions)


def test_the_greedy_copy_plays_the_same_game_in_every_row_and_the_original_still_samples() -> None:
    sampling = _untrained_e3t()
    taking_the_most_likely = greedy(sampling)
    assert taking_the_most_likely.policy is not sampling.policy
    assert taking_the_most_likely.policy.policy_net is sampling.policy.policy_net  # type: ignore[attr-defined]
    assert sampling.policy.deterministic is False  # type: ignore[attr-defined]
    same = _actions(taking_the_most_likely)
    assert (same == same[:, :1]).all()  # identical games: nothing is drawn
    drawn = _actions(sampling)
    assert not (drawn == drawn[:, :1]).all()  # an untrained net is near uniform: rows part at once


def test_a_greedy_contestant_has_its_own_cache_identity(tmp_path) -> None:
    path = tmp_path / "agent.safetensors"
    path.write_bytes(b"weights")
    sampled = contestant_identity(str(path), types.SimpleNamespace(deterministic=False))
    assert sampled is not None
    assert contestant_identity(str(path), types.SimpleNamespace()) == sampled  # old entries keep their key
    assert contestant_identity(str(path), types.SimpleNamespace(deterministic=True)) == sampled + ":greedy"


def test_the_comparison_subtracts_per_layout_and_names_the_higher_way_only_where_it_decides() -> None:
    rows = []
    for way, ring, average in (("sample", 100.0, 80.0), ("greedy", 90.0, 83.0)):
        for partner in ("bc_train", "h_proxy"):
            rows += [{"agent_method": "e3t", "partner_method": partner, "layout": "ring", "n_seeds": 5,
                      "mean": ring, "se": 2.0, "decoding": way},
                     {"agent_method": "e3t", "partner_method": partner, "layout": "average", "n_seeds": 2,
                      "mean": average, "se": 1.0, "decoding": way}]
    table = compare(pd.DataFrame(rows), decide_on="bc_train").set_index(["partner_method", "layout"])
    assert table.loc[("bc_train", "ring"), "greedy_minus_sample"] == pytest.approx(-10.0)
    assert table.loc[("bc_train", "average"), "greedy_minus_sample"] == pytest.approx(3.0)
    assert table.loc[("bc_train", "average"), "higher"] == "greedy"
    assert table.loc[("h_proxy", "average"), "higher"] == ""
    assert table.loc[("bc_train", "ring"), "higher"] == ""


def _cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return run(parser.parse_args(argv))


def test_the_command_plays_both_ways_and_skips_agents_without_a_switch(tmp_path, capsys) -> None:
    out = tmp_path / "decoding"
    code = _cli(["--agents", "agents/checkpoints/sp_cramped_room_s0.safetensors", "stay", "--partners", "bc_train",
                 "--layouts", "cramped_room", "--episodes", "2", "--out", str(out), "--no-progress", "--workers", "1"])
    assert code == 0
    games = pd.read_csv(out / "games.csv")
    assert games.groupby("decoding").size().to_dict() == {"greedy": 4, "sample": 4}  # 2 seats x 2 games
    assert set(games["agent"]) == {"sp_cramped_room_s0"}
    text = capsys.readouterr()
    assert "stay cannot take the most likely action; skipped" in text.err
    assert "| sp | greedy − sample |" in (out / "summary.md").read_text()


def test_the_command_refuses_to_decide_on_a_partner_it_does_not_play(tmp_path, capsys) -> None:
    code = _cli(["--agents", "agents/checkpoints/sp_cramped_room_s0.safetensors", "--partners", "stay",
                 "--layouts", "cramped_room", "--out", str(tmp_path)])
    assert code == 2
    assert "--decide-on 'bc_train' is not among the partners' methods (stay)" in capsys.readouterr().err
