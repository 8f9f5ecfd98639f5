"""Pieces shared by the population baselines (MEP, FCP, PBT): config, PPO update, checkpoints, run folders.

The baselines train plain ``PolicyNet`` policies (no partner-prediction module, no action input),
exactly what ``train sp`` saves, so their checkpoints load through ``agents.e3t_policy.policy_from_checkpoint``
(``agents.checkpoint.POLICY_LOADERS`` maps "mep", "fcp" and "pbt" to it). The two training loops
built on these pieces are ``agents.population_loop`` (a population of self-play-style members trained
together: MEP stage 1, FCP's partners, PBT) and ``agents.partner_pool`` (an ego trained against a
pool of frozen partners: MEP stage 2, FCP's best response).

Every run folder holds ``config.json``, ``resume.pt`` (the stage it is in and everything needed to
continue it bit for bit) and, when the run is complete, ``final.safetensors``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import torch
from torch import nn

from agents.checkpoint import CheckpointError, CheckpointHeader, load_checkpoint, save_checkpoint
from agents.e3t import TrainConfig as _E3T_DEFAULTS  # one source of truth for the shared PPO settings
from agents.networks import NetworkConfig, PolicyNet
from agents.overcooked.encoding import LOSSLESS_CHANNELS, LOSSLESS_VERSION
from agents.overcooked.layouts import Layout
from agents.ppo import minibatch_indices, normalize, ppo_policy_loss, ppo_value_loss
from agents.run_folder import RunConfigError, RunFolderError, saved_settings

CHECKPOINT_FILE = "checkpoint.safetensors"
FINAL_FILE = "final.safetensors"
MUTABLE_HYPERS = ("lr", "ent_coef", "clip", "gae_lambda", "vf_coef")
"""The PPO settings each population member carries itself (PBT mutates them)."""


@dataclass(frozen=True)
class BaselineConfig:
    """PPO settings shared by the baselines; the defaults are E3T's (``agents.e3t.TrainConfig``)."""

    algorithm: str = "baseline"
    """Recorded in checkpoints ('mep', 'fcp', 'pbt')."""
    layout: str = "cramped_room"
    """Layout name (or .layout path)."""
    layout_grid: str = ""
    """Inline grid rows separated by '/', used instead of the layout file when given (tests)."""
    rules: str = "paper"
    """Engine rule set: 'paper' or 'overcooked-ai'."""
    horizon: int = 400
    """Steps per episode."""
    seed: int = 0
    """Seed of every random draw of the run."""
    total_steps: int = 5_000_000
    """Environment steps per trained policy (each population member and the ego each get this many)."""
    num_envs: int = _E3T_DEFAULTS.num_envs
    """Parallel environments per trained policy (a population of N steps N x num_envs in one engine batch)."""
    num_steps: int = _E3T_DEFAULTS.num_steps
    """Steps per environment per rollout; batch per policy = num_envs * num_steps."""
    epochs: int = _E3T_DEFAULTS.epochs
    """PPO epochs per update."""
    minibatches: int = _E3T_DEFAULTS.minibatches
    """PPO minibatches per epoch."""
    lr: float = _E3T_DEFAULTS.lr
    """Adam learning rate."""
    adam_eps: float = _E3T_DEFAULTS.adam_eps
    """Adam epsilon."""
    gamma: float = _E3T_DEFAULTS.gamma
    """Discount."""
    gae_lambda: float = _E3T_DEFAULTS.gae_lambda
    """GAE lambda."""
    clip: float = _E3T_DEFAULTS.clip
    """PPO ratio clip."""
    clip_value: bool = _E3T_DEFAULTS.clip_value
    """Clip the value change to ``clip`` as baselines' ppo2 does (off, as E3T's: with clip 0.05 it starves the
    value head)."""
    vf_coef: float = _E3T_DEFAULTS.vf_coef
    """Value-loss coefficient."""
    ent_coef: float = _E3T_DEFAULTS.ent_coef
    """Entropy-bonus coefficient of the PPO loss."""
    max_grad_norm: float = _E3T_DEFAULTS.max_grad_norm
    """Gradient-norm clip."""
    shaping_horizon: int = _E3T_DEFAULTS.shaping_horizon
    """Steps (of each policy) over which the shaped-reward weight anneals linearly from 1 to 0."""
    channels: int = _E3T_DEFAULTS.channels
    """Conv channels (Table 4)."""
    hidden: int = _E3T_DEFAULTS.hidden
    """Fully connected width (Table 4)."""
    threads: int = 1
    """torch CPU threads (1, as E3T's: two threads on the shared 2-core machine ran several times slower)."""
    precision: str = _E3T_DEFAULTS.precision
    """What the conv trunks compute in: 'float32', 'bfloat16' or 'auto' (as E3T's ``precision``)."""
    checkpoint_minutes: float = 5.0
    """Minutes between resume checkpoints (one is always written at the end of each stage)."""

    @property
    def batch_size(self) -> int:
        """Environment steps per update of one policy."""
        return self.num_envs * self.num_steps

    @property
    def num_updates(self) -> int:
        return max(1, math.ceil(self.total_steps / self.batch_size))


C = TypeVar("C", bound=BaselineConfig)


def plain_network_config(config: BaselineConfig, layout: Layout) -> NetworkConfig:
    """The Table 4 policy network without the partner-action input (what self-play uses)."""
    return NetworkConfig(in_channels=LOSSLESS_CHANNELS, height=layout.height, width=layout.width,
                         channels=config.channels, hidden=config.hidden, action_input=False)


def initial_hypers(config: BaselineConfig) -> dict[str, float]:
    return {name: float(getattr(config, name)) for name in MUTABLE_HYPERS}


# ----------------------------------------------------------------------------------------------
# PPO update of one plain policy.


def ppo_update(net: PolicyNet, optimizer: torch.optim.Optimizer, *, obs: torch.Tensor, actions: torch.Tensor,
               logprobs: torch.Tensor, values: torch.Tensor, advantages: torch.Tensor, returns: torch.Tensor,
               hypers: dict[str, float], config: BaselineConfig, generator: torch.Generator,
               timing: dict[str, float]) -> dict[str, float]:
    """``config.epochs`` epochs of clipped PPO on a flattened batch; returns the mean losses.

    ``hypers`` holds the policy's own lr, ent_coef, clip and vf_coef (a PBT member's may differ
    from the config's); the learning rate is written into the optimiser first.
    """
    for group in optimizer.param_groups:
        group["lr"] = hypers["lr"]
    clip = hypers["clip"]
    stats: dict[str, list[float]] = {"pg": [], "v": [], "ent": [], "kl": [], "clipfrac": []}
    for _epoch in range(config.epochs):
        for mb in minibatch_indices(len(actions), config.minibatches, generator=generator):
            t0 = time.perf_counter()
            logits, new_value = net(obs[mb])
            logp_all = torch.log_softmax(logits, dim=1)
            new_logp = logp_all.gather(1, actions[mb].unsqueeze(1)).squeeze(1)
            entropy = -(logp_all.exp() * logp_all).sum(dim=1).mean()
            pg_loss, approx_kl, clipfrac = ppo_policy_loss(new_logprob=new_logp, old_logprob=logprobs[mb],
                                                           advantages=normalize(advantages[mb]), clip=clip)
            v_loss = ppo_value_loss(new_value=new_value, old_value=values[mb], returns=returns[mb],
                                    clip=clip if config.clip_value else None)
            loss = pg_loss - hypers["ent_coef"] * entropy + hypers["vf_coef"] * v_loss
            t1 = time.perf_counter()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(net.parameters(), config.max_grad_norm)
            optimizer.step()
            timing["update_forward"] += t1 - t0
            timing["update_backward"] += time.perf_counter() - t1
            for key, val in (("pg", pg_loss), ("v", v_loss), ("ent", entropy), ("kl", approx_kl),
                             ("clipfrac", clipfrac)):
                stats[key].append(float(val.detach()))
    return {key: float(sum(vals) / len(vals)) for key, vals in stats.items()}


LOSS_NAMES = {"pg": "losses/policy_loss", "v": "losses/value_loss", "ent": "losses/entropy",
              "kl": "losses/approx_kl", "clipfrac": "losses/clipfrac"}
TIMING_PARTS = ("engine", "encode", "forward", "update_forward", "update_backward")


# ----------------------------------------------------------------------------------------------
# Checkpoints.


def _jsonable(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def write_plain_checkpoint(path: Path, *, config: BaselineConfig, net: PolicyNet, steps: int,
                           metrics: dict[str, float]) -> Path:
    """A checkpoint in SP's layout (``policy.*`` tensors, no predictor) that ``agents.load_policy`` reads."""
    header = CheckpointHeader(
        algorithm=config.algorithm, layout=config.layout, encoding=LOSSLESS_VERSION,
        network={**net.config.to_dict(), "predictor": False}, rules=config.rules, seat_handling="both",
        steps=steps, metrics={k: _jsonable(v) for k, v in metrics.items()}, config=dataclasses.asdict(config))
    return save_checkpoint(path, tensors={f"policy.{k}": v for k, v in net.state_dict().items()}, header=header)


def load_plain_net(path: Path, *, layout: str | None = None) -> PolicyNet:
    """The policy network of a checkpoint without a predictor or action input (SP, MEP, FCP, PBT), in eval mode;
    ``layout`` (if given) must be the one it was trained on."""
    header, tensors = load_checkpoint(path)
    if layout is not None and header.layout != layout:
        raise CheckpointError(path, f"trained on layout {header.layout!r}, not {layout!r}")
    if header.encoding != LOSSLESS_VERSION:
        raise CheckpointError(path, f"observation encoding {header.encoding!r}; partners must read {LOSSLESS_VERSION}")
    net_args = dict(header.network)
    if net_args.pop("predictor", False) or net_args.get("action_input", False):
        raise CheckpointError(path, "a partner must be a plain policy (no partner-prediction module or action input)")
    net = PolicyNet(NetworkConfig(**net_args))
    net.load_state_dict({k[len("policy."):]: v for k, v in tensors.items() if k.startswith("policy.")}, strict=True)
    return net.eval()


# ----------------------------------------------------------------------------------------------
# Run folders, metrics, progress.


def progress_bar(*, total: int, initial: int, desc: str) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, initial=min(initial, total), unit="step", unit_scale=True, dynamic_ncols=True, desc=desc)


# ----------------------------------------------------------------------------------------------
# Command line: one --option per config field, documented by the field docstrings of every class
# in the config's hierarchy.


def add_config_arguments(parser: argparse.ArgumentParser, cls: type[BaselineConfig]) -> None:
    """``--option`` per field of ``cls`` (``algorithm`` excluded) plus ``--steps --out --resume --no-progress``."""
    from agents.__main__ import add_dataclass_arguments, field_docs

    defaults = {f.name: f.default for f in dataclasses.fields(cls)}
    done = {"algorithm"}
    for klass in cls.__mro__:  # the most derived class documents (and may redeclare) its fields first
        if not dataclasses.is_dataclass(klass):
            continue
        own = set(field_docs(klass)) - done
        add_dataclass_arguments(parser, klass, skip=[f.name for f in dataclasses.fields(klass) if f.name not in own],
                                defaults=defaults)
        done |= own
    parser.add_argument("--steps", dest="total_steps", type=float, default=argparse.SUPPRESS,
                        help="alias of --total-steps")
    parser.add_argument("--out", type=Path, required=True,
                        help="run folder (created; refused if it exists unless --resume)")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out where it stopped")
    parser.add_argument("--no-progress", action="store_true", help="no tqdm bar (for logs)")


def config_from_args(cls: type[C], args: argparse.Namespace) -> C:
    """The config the command line asks for; on ``--resume`` the run's own settings stand in for the
    options not given."""
    names = {f.name for f in dataclasses.fields(cls)}
    values = {k: v for k, v in vars(args).items() if k in names}
    if getattr(args, "resume", False):
        values = {**saved_settings(args.out, cls), **values}
    if "total_steps" in values:
        values["total_steps"] = int(values["total_steps"])
    return cls(**values)


@dataclass
class RunResult:
    """What a baseline's ``train`` returns."""

    checkpoint: Path | None
    """``final.safetensors`` when complete, else the latest ego checkpoint (None while a first stage trains)."""
    metrics: dict[str, float]
    """The last update's metrics."""
    histories: dict[str, list[dict[str, float]]]
    """Every update's metrics from this call, per stage ('population', 'ego')."""
    done: bool
    """The whole run is complete."""


def run_train_command(cls: type[C], train: Callable[..., RunResult], args: argparse.Namespace) -> int:
    """The body of ``python -m agents train mep|fcp|pbt``: build the config, train, print the result."""
    try:
        result = train(config_from_args(cls, args), out=args.out, resume=args.resume, progress=not args.no_progress)
    except (RunFolderError, RunConfigError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"final checkpoint: {result.checkpoint}" if result.done else f"stopped early; latest: {result.checkpoint}")
    for key, value in result.metrics.items():
        print(f"  {key}: {value}")
    return 0
