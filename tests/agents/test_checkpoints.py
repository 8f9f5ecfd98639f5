import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

import agents
from agents.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from agents.e3t import TrainConfig, write_policy_checkpoint
from agents.e3t_policy import E3TPolicy
from agents.networks import NetworkConfig, PartnerPredictor, PolicyNet
from agents.overcooked import FEATURES_VERSION, Engine, LosslessEncoder, load_layout


def _checkpoint(tmp_path: Path, *, predictor: bool = True, layout: str = "cramped_room") -> tuple[Path, TrainConfig]:
    lay = load_layout(layout)
    config = TrainConfig(layout=layout, use_predictor=predictor)
    net_config = NetworkConfig(in_channels=26, height=lay.height, width=lay.width, action_input=predictor)
    torch.manual_seed(1)
    policy_net = PolicyNet(net_config)
    pred = PartnerPredictor(net_config) if predictor else None
    path = write_policy_checkpoint(tmp_path / "agent.safetensors", config=config, policy_net=policy_net,
                                   predictor=pred, steps=1234, metrics={"charts/sparse_return": 100.0})
    return path, config


def _random_states(engine: Engine, n: int, seed: int):
    rng = np.random.default_rng(seed)
    state = engine.reset(n)
    for _ in range(int(rng.integers(5, 40))):
        state = engine.step(state, rng.integers(0, 6, size=(n, 2))).state
    return state


def test_checkpoint_header_records_what_evaluation_needs(tmp_path):
    path, _ = _checkpoint(tmp_path)
    header, tensors = load_checkpoint(path)
    assert (header.algorithm, header.layout, header.encoding, header.seat_handling) == (
        "e3t", "cramped_room", "lossless-v1", "both")
    assert header.steps == 1234 and header.network["predictor"] is True and header.network["channels"] == 25
    assert any(k.startswith("predictor.") for k in tensors)


@pytest.mark.parametrize("predictor", [True, False])
def test_saved_policy_loads_and_acts_identically(tmp_path, predictor):
    path, _ = _checkpoint(tmp_path, predictor=predictor)
    header, tensors = load_checkpoint(path)
    loaded = agents.load_policy(path, layout="cramped_room")
    assert isinstance(loaded, E3TPolicy)
    net_config = NetworkConfig(in_channels=26, height=4, width=5, action_input=predictor)
    torch.manual_seed(1)
    original = E3TPolicy(policy_net=PolicyNet(net_config), predictor=PartnerPredictor(net_config) if predictor
                         else None, layout=load_layout("cramped_room"))
    engine = Engine(load_layout("cramped_room"))
    obs = torch.from_numpy(LosslessEncoder(engine).encode(_random_states(engine, 64, 0))[:, 0])
    hist_obs = torch.rand(64, 5, 26, 4, 5)
    hist_act = torch.randint(-1, 6, (64, 5))
    for deterministic in (True, False):
        a1, p1, q1 = original.act_batch(obs, hist_obs, hist_act, deterministic=deterministic,
                                        generator=torch.Generator().manual_seed(3))
        a2, p2, q2 = loaded.act_batch(obs, hist_obs, hist_act, deterministic=deterministic,
                                      generator=torch.Generator().manual_seed(3))
        assert np.array_equal(a1, a2)
        torch.testing.assert_close(p1, p2, rtol=0, atol=0)
    assert (q1 is None) == (not predictor)


def test_loaded_policy_sessions_play_the_same_game(tmp_path):
    path, _ = _checkpoint(tmp_path)
    layout = load_layout("cramped_room")
    a, b = agents.load_policy(path), agents.load_policy(path)
    engine = Engine(layout, horizon=30)
    games = []
    for policy in (a, b):
        s0, s1 = policy.session(layout=layout, seat=0, seed=5), policy.session(layout=layout, seat=1, seed=6)
        state, last, actions = engine.reset(1), (None, None), []
        for _ in range(45):  # crosses an episode boundary
            joint = (s0.act(state, last[1]), s1.act(state, last[0]))
            actions.append(joint)
            state = engine.step(state, np.array([joint])).state
            last = joint
        games.append(actions)
    assert games[0] == games[1]
    assert len(set(games[0])) > 1


def test_truncated_checkpoint_error_names_the_file(tmp_path):
    path, _ = _checkpoint(tmp_path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError) as info:
        agents.load_policy(path)
    assert str(path) in str(info.value)


def test_corrupt_checkpoint_error_names_the_file(tmp_path):
    path = tmp_path / "garbage.safetensors"
    path.write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00not json at all and more bytes")
    with pytest.raises(CheckpointError) as info:
        agents.load_policy(path)
    assert str(path) in str(info.value)


def test_checkpoint_for_another_layout_is_refused(tmp_path):
    path, _ = _checkpoint(tmp_path)
    with pytest.raises(CheckpointError, match="asymmetric_advantages") as info:
        agents.load_policy(path, layout="asymmetric_advantages")
    assert str(path) in str(info.value)


def test_checkpoint_with_another_encoding_is_refused(tmp_path):
    path, _ = _checkpoint(tmp_path)
    header, tensors = load_checkpoint(path)
    save_checkpoint(path, tensors=tensors, header=dataclasses.replace(header, encoding=FEATURES_VERSION))
    with pytest.raises(CheckpointError, match="encoding") as info:
        agents.load_policy(path)
    assert str(path) in str(info.value)


def test_weights_that_do_not_fit_the_layout_are_refused(tmp_path):
    path, _ = _checkpoint(tmp_path)
    header, tensors = load_checkpoint(path)
    # cramped_room weights under a header that claims a 9x5 layout
    save_checkpoint(path, tensors=tensors, header=dataclasses.replace(
        header, layout="asymmetric_advantages", network={**header.network, "height": 5, "width": 9}))
    with pytest.raises(CheckpointError, match="weights do not match") as info:
        agents.load_policy(path)
    assert str(path) in str(info.value)


def test_checkpoint_with_a_missing_tensor_is_refused(tmp_path):
    path, _ = _checkpoint(tmp_path)
    header, tensors = load_checkpoint(path)
    del tensors["policy.logits.weight"]
    save_checkpoint(path, tensors=tensors, header=header)
    with pytest.raises(CheckpointError, match="logits.weight"):
        agents.load_policy(path)
