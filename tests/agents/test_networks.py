import warnings

import pytest
import torch
from torch import nn

from agents import networks
from agents.networks import NetworkConfig, PartnerPredictor, PolicyNet, history_valid, set_precision, window_pairs

CONFIG = NetworkConfig(in_channels=26, height=4, width=5)


def test_policy_net_has_the_table_4_layers():
    net = PolicyNet(CONFIG)
    convs = [m for m in net.trunk.modules() if isinstance(m, nn.Conv2d)]
    assert [(c.out_channels, c.kernel_size) for c in convs] == [(25, (5, 5)), (25, (3, 3)), (25, (3, 3))]
    assert [m.out_features for m in net.body if isinstance(m, nn.Linear)] == [64, 64, 64]
    logits, value = net(torch.zeros(7, 26, 4, 5), torch.full((7, 6), 1 / 6))
    assert logits.shape == (7, 6) and value.shape == (7,)


def test_policy_without_action_input_ignores_no_distribution():
    net = PolicyNet(NetworkConfig(in_channels=26, height=4, width=5, action_input=False))
    logits, _ = net(torch.zeros(2, 26, 4, 5))
    assert logits.shape == (2, 6)


def test_history_slots_before_the_episode_start_are_padding():
    valid = history_valid(torch.tensor([0, 2, 5, 9]), 5)
    assert valid.tolist() == [[False] * 5, [False, False, False, True, True], [True] * 5, [True] * 5]


def _pairs_with_ids(t_len, n, k):
    # pair embedding of buffer row r (row k is rollout step 0), env e = the number 100 * e + r
    rows = torch.arange(k + t_len).view(-1, 1, 1).float()
    envs = torch.arange(n).view(1, -1, 1).float()
    return (100 * envs + rows).expand(k + t_len, n, 3).contiguous()


def test_windows_are_padded_at_episode_start_and_never_cross_a_reset():
    k, t_len, n = 5, 12, 2
    pairs = _pairs_with_ids(t_len, n, k)
    pad = torch.full((3,), -1.0)
    # env 0: an episode that began 3 steps before the rollout and resets at rollout step 6;
    # env 1: an episode that is long under way.
    ts = torch.tensor([[3, 4, 5, 6, 7, 8, 0, 1, 2, 3, 4, 5], list(range(50, 62))]).T
    w = window_pairs(pairs, pad, ts, k)[..., 0]  # (T, N, k)
    assert w[0, 0].tolist() == [-1, -1, 2, 3, 4]  # 3 steps into its episode: the 3 rows before step 0
    assert w[6, 0].tolist() == [-1] * 5  # the first step after the reset sees nothing of the last episode
    assert w[8, 0].tolist() == [-1, -1, -1, 11, 12]  # rollout steps 6 and 7 (rows 11 and 12)
    assert w[11, 0].tolist() == [11, 12, 13, 14, 15]
    assert w[0, 1].tolist() == [100, 101, 102, 103, 104]  # env 1 reads the prefix rows, oldest first
    assert w[11, 1].tolist() == [111, 112, 113, 114, 115]


def test_gathered_windows_give_the_same_prediction_as_explicit_histories():
    torch.manual_seed(0)
    pred = PartnerPredictor(CONFIG)
    k, t_len, n = 5, 9, 3
    obs = torch.rand(k + t_len, n, 26, 4, 5)
    act = torch.randint(0, 6, (k + t_len, n))
    ts = torch.tensor([[2, 3, 4, 0, 1, 2, 3, 4, 5], list(range(7, 16)), list(range(0, 9))]).T
    with torch.no_grad():
        emb = pred.embed(obs.flatten(0, 1)).view(k + t_len, n, -1)
        windows = window_pairs(pred.pair(emb, act), pred.pad_pair(), ts, k)
        gathered = pred.logits_from(emb[k:].flatten(0, 1), windows.flatten(0, 1)).view(t_len, n, 6)
        for t in range(t_len):
            hist_obs = obs[t:t + k].transpose(0, 1).clone()  # (N, k, ...) rows t..t+k-1 = steps t-k..t-1
            hist_act = act[t:t + k].T.clone()
            valid = history_valid(ts[t], k)
            hist_act[~valid] = -1
            hist_obs[~valid] = 123.0  # whatever a padded slot holds must not matter
            explicit = pred(obs[k + t], hist_obs, hist_act)
            torch.testing.assert_close(explicit, gathered[t], rtol=1e-4, atol=1e-5)


def test_a_bfloat16_trunk_computes_its_convolutions_in_bfloat16_and_returns_float32():
    torch.manual_seed(0)
    net = PolicyNet(CONFIG)
    obs, dist = (torch.rand(8, 26, 4, 5) < 0.2).float(), torch.full((8, 6), 1 / 6)
    exact, _ = net(obs, dist)
    seen: list[torch.dtype] = []
    net.trunk.conv2.register_forward_hook(lambda module, inputs, output: seen.append(output.dtype))
    set_precision([net], "bfloat16")
    logits, value = net(obs, dist)
    assert seen == [torch.bfloat16] and logits.dtype == value.dtype == torch.float32
    assert not torch.equal(logits, exact)  # it really is another computation ...
    torch.testing.assert_close(logits, exact, atol=0.02, rtol=0.0)  # ... of the same function
    (logits.sum() + value.sum()).backward()
    assert all(p.grad is not None and p.grad.dtype == torch.float32 for p in net.parameters())
    set_precision([net], "float32")
    assert torch.equal(net(obs, dist)[0], exact)


@pytest.mark.parametrize("native", [True, False])
def test_auto_precision_is_bfloat16_only_where_the_cpu_has_it_natively(monkeypatch, native):
    monkeypatch.setattr(networks, "native_bfloat16", lambda: native)
    net = PolicyNet(CONFIG)
    assert set_precision([net], "auto") == ("bfloat16" if native else "float32")
    assert net.trunk.in_bfloat16 is native


def test_asking_for_bfloat16_on_a_cpu_that_emulates_it_warns_and_still_does_it(monkeypatch):
    net = PolicyNet(CONFIG)
    monkeypatch.setattr(networks, "native_bfloat16", lambda: False)
    with pytest.warns(UserWarning, match="no native bfloat16.*'auto'"):
        assert set_precision([net], "bfloat16") == "bfloat16"
    assert net.trunk.in_bfloat16
    monkeypatch.setattr(networks, "native_bfloat16", lambda: True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        set_precision([net], "bfloat16")
        set_precision([net], "float32")


def test_an_unknown_precision_lists_the_known_ones():
    with pytest.raises(ValueError, match="float32, bfloat16, auto"):
        set_precision([PolicyNet(CONFIG)], "float16")
