"""The networks of the E3T paper's Table 4, shared by E3T, self-play and the population baselines.

- ``ConvTrunk``: 3 conv layers of 25 channels, kernels 5x5 ("same"), 3x3 ("same"), 3x3 ("valid"),
  LeakyReLU after each, flattened: the state embedding of human_aware_rl's PPO network.
- ``PolicyNet``: the state embedding, concatenated with an embedding of the (predicted) partner
  action distribution when ``action_input`` is on, then 3 x (FC 64 + LeakyReLU), then heads for
  the 6 action logits and the value (one shared trunk, as in human_aware_rl).
- ``PartnerPredictor``: E3T's partner-modelling module. Each of the last k (observation,
  partner action) pairs is embedded by its own conv trunk, the action one-hot appended, and
  3 x (FC 64 + LeakyReLU); the k pair embeddings are concatenated and read by the context encoder
  3 x (FC 64 + LeakyReLU), FC 64 + tanh; the head reads the context and the current observation's
  embedding, FC 64 + LeakyReLU, FC 6 (logits of the partner's next action).

Padding: a history slot before the episode started has partner action -1; its pair embedding
is the embedding of an all-zero observation with an all-zero action vector, whatever
observation the slot holds. History arrays are ordered oldest first, so padding sits at the
front. The predictor's pieces (``embed``, ``pair``, ``logits_from``) are public so that training
can embed each observation once and gather the k-step windows from a rollout.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable
from dataclasses import asdict, dataclass

import torch
from torch import nn
from torch.nn import functional as F

from agents.overcooked.engine import NUM_ACTIONS

LEAKY_SLOPE = 0.01
PRECISIONS = ("float32", "bfloat16", "auto")
"""What the conv trunks may compute in (``set_precision``); 'auto' is bfloat16 where the CPU runs it natively."""


@dataclass(frozen=True)
class NetworkConfig:
    """Constructor arguments of the Table 4 networks (stored in checkpoint headers)."""

    in_channels: int
    """Observation channels (26 for the lossless encoding)."""
    height: int
    """Grid height of the layout."""
    width: int
    """Grid width of the layout."""
    channels: int = 25
    """Conv channels per layer."""
    hidden: int = 64
    """Width of every fully connected layer."""
    action_input: bool = True
    """Whether the policy reads a partner action distribution (off for self-play and E3T(+R))."""
    context_len: int = 5
    """k, the number of (observation, partner action) pairs the predictor reads."""

    def to_dict(self) -> dict[str, int | bool]:
        return asdict(self)


class ConvTrunk(nn.Module):
    """(B, C, H, W) -> (B, channels * (H - 2) * (W - 2)) state embedding (float32 out)."""

    in_bfloat16 = False
    """Compute the convolutions in bfloat16 (``set_precision``); the weights stay float32."""

    def __init__(self, *, in_channels: int, height: int, width: int, channels: int) -> None:
        super().__init__()
        if height < 3 or width < 3:
            raise ValueError(f"the conv stack needs a grid of at least 3x3, got {height}x{width}")
        self.conv1 = nn.Conv2d(in_channels, channels, 5, padding=2)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1)
        self.conv3 = nn.Conv2d(channels, channels, 3, padding=0)
        self.out_dim = channels * (height - 2) * (width - 2)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        # Channels-last input: oneDNN's kernels for these small convs run faster on it (PPO update,
        # forward + backward + Adam at minibatch 2,000, one thread, both layouts alternated in one process:
        # +18% on cramped_room's 5x4 grid, +38% on asymmetric_advantages' 9x5). Same values, other layout.
        obs = obs.contiguous(memory_format=torch.channels_last)
        with torch.autocast(obs.device.type, dtype=torch.bfloat16, enabled=self.in_bfloat16):
            x = F.leaky_relu(self.conv1(obs), LEAKY_SLOPE)
            x = F.leaky_relu(self.conv2(x), LEAKY_SLOPE)
            x = F.leaky_relu(self.conv3(x), LEAKY_SLOPE)
        return x.flatten(1).float()


def check_precision(precision: str) -> None:
    """Refuse a precision that is not one of PRECISIONS, naming them."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")


def native_bfloat16() -> bool:
    """Whether oneDNN runs bfloat16 convolutions natively on this CPU (AMX or AVX512-BF16).

    Elsewhere it emulates them, and they are slower than float32, not faster: on a 2-core AVX2 AMD EPYC
    (Zen 3) E3T trained at 53 env steps/s in bfloat16 against 382 in float32 (``bench train``).
    """
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):  # a torch build without oneDNN
        return False


def resolve_precision(precision: str) -> str:
    """The precision ``precision`` means on this machine: 'auto' is 'bfloat16' if ``native_bfloat16()``,
    else 'float32'; the others mean themselves."""
    check_precision(precision)
    if precision == "auto":
        return "bfloat16" if native_bfloat16() else "float32"
    return precision


def set_precision(modules: Iterable[nn.Module], precision: str) -> str:
    """Make the conv trunks inside ``modules`` compute in ``precision`` (one of PRECISIONS); returns
    what they compute in ('auto' resolved by ``resolve_precision``).

    'bfloat16' runs only the convolutions, forward and backward, in bfloat16 (autocast); the weights,
    the fully connected layers, the logits, losses and Adam stay float32, so PPO's probability ratios
    keep full precision. Why: the convolutions are most of an update, and on CPUs with AMX or
    AVX512-BF16 they run about twice as fast (``python -m agents bench train --precision bfloat16``).
    Asked for by name on a CPU that only emulates it, it warns: 'auto' is the setting that is fast on both.
    """
    resolved = resolve_precision(precision)
    if precision == "bfloat16" and not native_bfloat16():
        warnings.warn("this CPU has no native bfloat16 (AMX or AVX512-BF16): bfloat16 convolutions are "
                      "emulated and several times slower than float32; use precision 'auto' or 'float32'",
                      stacklevel=2)
    for module in modules:
        for sub in module.modules():
            if isinstance(sub, ConvTrunk):
                sub.in_bfloat16 = resolved == "bfloat16"
    return resolved


def _mlp(in_dim: int, hidden: int, layers: int) -> nn.Sequential:
    modules: list[nn.Module] = []
    for i in range(layers):
        modules += [nn.Linear(in_dim if i == 0 else hidden, hidden), nn.LeakyReLU(LEAKY_SLOPE)]
    return nn.Sequential(*modules)


class PolicyNet(nn.Module):
    """Actor-critic: ``forward(obs, partner_dist) -> (logits (B, 6), value (B,))``."""

    def __init__(self, config: NetworkConfig) -> None:
        super().__init__()
        self.config = config
        self.trunk = ConvTrunk(in_channels=config.in_channels, height=config.height, width=config.width,
                               channels=config.channels)
        in_dim = self.trunk.out_dim
        if config.action_input:
            self.action_embed = nn.Sequential(nn.Linear(NUM_ACTIONS, config.hidden), nn.LeakyReLU(LEAKY_SLOPE))
            in_dim += config.hidden
        self.body = _mlp(in_dim, config.hidden, 3)
        self.logits = nn.Linear(config.hidden, NUM_ACTIONS)
        self.value = nn.Linear(config.hidden, 1)

    def forward(self, obs: torch.Tensor, partner_dist: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.trunk(obs)
        if self.config.action_input:
            if partner_dist is None:
                raise ValueError("this policy reads a partner action distribution; none was given")
            x = torch.cat([x, self.action_embed(partner_dist)], dim=1)
        h = self.body(x)
        return self.logits(h), self.value(h).squeeze(1)


class PartnerPredictor(nn.Module):
    """Predicts the partner's next action from the last k (obs, partner action) pairs and the obs."""

    def __init__(self, config: NetworkConfig) -> None:
        super().__init__()
        self.config = config
        self.k = config.context_len
        self.trunk = ConvTrunk(in_channels=config.in_channels, height=config.height, width=config.width,
                               channels=config.channels)
        d = self.trunk.out_dim
        self.pair_mlp = _mlp(d + NUM_ACTIONS, config.hidden, 3)
        self.context = nn.Sequential(_mlp(self.k * config.hidden, config.hidden, 3),
                                     nn.Linear(config.hidden, config.hidden), nn.Tanh())
        self.head = nn.Sequential(nn.Linear(config.hidden + d, config.hidden), nn.LeakyReLU(LEAKY_SLOPE),
                                  nn.Linear(config.hidden, NUM_ACTIONS))

    def embed(self, obs: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) -> (B, D): the conv embedding, computed once per observation."""
        return self.trunk(obs)

    def pair(self, emb: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Pair embeddings (..., hidden) from observation embeddings (..., D) and actions (...,), -1 = pad."""
        valid = action >= 0
        onehot = F.one_hot(action.clamp(min=0).long(), NUM_ACTIONS).to(emb.dtype) * valid.unsqueeze(-1)
        return self.pair_mlp(torch.cat([emb, onehot], dim=-1))

    def pad_pair(self) -> torch.Tensor:
        """(hidden,): the pair embedding of a slot before the episode started."""
        c = self.config
        zero = torch.zeros(1, c.in_channels, c.height, c.width)
        return self.pair(self.embed(zero), torch.full((1,), -1, dtype=torch.long))[0]

    def logits_from(self, emb: torch.Tensor, pairs: torch.Tensor) -> torch.Tensor:
        """Logits (B, 6) from the current observation's embedding (B, D) and k pair embeddings (B, k, hidden)."""
        context = self.context(pairs.flatten(1))
        return self.head(torch.cat([context, emb], dim=1))

    def forward(self, obs: torch.Tensor, hist_obs: torch.Tensor, hist_act: torch.Tensor) -> torch.Tensor:
        """Logits (B, 6) from obs (B, C, H, W), hist_obs (B, k, C, H, W), hist_act (B, k) oldest first."""
        b, k = hist_act.shape
        if k != self.k:
            raise ValueError(f"the predictor reads {self.k} history steps, got {k}")
        valid = hist_act >= 0
        emb = self.embed(obs)
        hist_emb = self.embed(hist_obs.flatten(0, 1)).view(b, k, -1)
        pairs = torch.where(valid.unsqueeze(-1), self.pair(hist_emb, hist_act), self.pad_pair())
        return self.logits_from(emb, pairs)


def history_valid(timestep: torch.Tensor, k: int) -> torch.Tensor:
    """(..., k) bool: which history slots (oldest first, slot i is k - i steps back) lie inside the episode."""
    back = torch.arange(k, 0, -1, device=timestep.device)
    return back <= timestep.unsqueeze(-1)


def window_pairs(pairs: torch.Tensor, pad: torch.Tensor, timestep: torch.Tensor, k: int) -> torch.Tensor:
    """The k-step history windows of every rollout step, gathered from per-step pair embeddings.

    ``pairs`` (k + T, N, E) holds the pair embedding of each of the k steps before the rollout and
    of its T steps; ``timestep`` (T, N) is each step's time within its episode. Returns (T, N, k, E):
    step t's window is the pairs of steps t-k..t-1, oldest first, and a slot that lies before the
    step's episode began (more than ``timestep`` steps back) is ``pad``, so nothing leaks across
    an episode boundary.
    """
    t_len = timestep.shape[0]
    windows = pairs.unfold(0, k, 1)[:t_len].permute(0, 1, 3, 2)  # (T, N, k, E), slot i = step t-k+i
    return torch.where(history_valid(timestep, k).unsqueeze(-1), windows, pad)
