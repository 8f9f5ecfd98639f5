"""E3T (and self-play) trained with PPO on the batched engine: one readable script, CleanRL style.

E3T (NeurIPS 2023) in one paragraph: the ego policy is trained against a *mixture partner*
pi_p = eps * uniform + (1 - eps) * pi_partner, where pi_partner is a copy of the ego that is
soft-updated after every PPO update (partner <- 0.9 partner + 0.1 ego) and whose
predicted-partner input is a softmax of Gaussian noise (the asymmetric inputs that break
self-play conventions). A *partner-prediction module* reads the last k = 5 (observation,
partner action) pairs and the current observation and predicts the partner's next action;
the ego policy reads that prediction. The module is trained on cross-entropy with its own Adam.
Both seats are trained: the ego plays player 0 in the even environments and player 1 in the odd.

Switches give the paper's ablations from the same loop: self-play (``train sp``: eps 0, no
module, the partner is the ego itself), E3T(+R) (``--no-use-predictor``), E3T(+P) (``--eps 0``).

Run folder: ``config.json``, ``metrics.csv``, ``tb/`` (TensorBoard), ``checkpoint.safetensors``
(latest policy, loadable by ``agents.load_policy``), ``resume.pt`` (everything needed to continue
bit for bit: weights, optimiser and RNG states, engine state, partner history, counters),
``final.safetensors`` and ``curves.png`` when the run completes.
The policy a checkpoint loads into (sessions for the server, batched play for the harness) lives in
``agents.e3t_policy``.

Speed (the network dominates on a CPU): all environments step as one engine batch, the ego,
partner and predictor each run once per step on the whole batch, and the predictor embeds each
observation once, both while acting (a ring of pair embeddings) and while training (it trains
on minibatches of whole environment columns and gathers every 5-step window from one embedding
pass, see ``agents.networks.window_pairs``).
"""

from __future__ import annotations

import csv
import dataclasses
import fcntl
import json
import math
import os
import signal
import tempfile
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from agents.atomic_file import atomic_write
from agents.checkpoint import MANIFEST_NAME, CheckpointHeader, manifest_entries, save_checkpoint
from agents.networks import (
    NetworkConfig,
    PartnerPredictor,
    PolicyNet,
    history_valid,
    set_precision,
    window_pairs,
)
from agents.overcooked.encoding import LOSSLESS_CHANNELS, LOSSLESS_VERSION, LosslessEncoder
from agents.overcooked.engine import NUM_ACTIONS, Engine, State
from agents.overcooked.layouts import Layout
from agents.ppo import (
    RolloutBuffer,
    categorical_sample,
    compute_gae,
    linear_schedule,
    minibatch_indices,
    normalize,
    ppo_policy_loss,
    ppo_value_loss,
    seed_everything,
    soft_update,
    step_with_partner,
)
from agents.run_folder import RESUME_FILE, open_run, run_layout
from agents.run_folder import save_resume as write_resume

CHECKPOINT_FILE = "checkpoint.safetensors"
FINAL_FILE = "final.safetensors"
ALGORITHMS = ("e3t", "sp")


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on (saved as config.json and in every checkpoint)."""

    algorithm: str = "e3t"
    """'e3t' or 'sp' (recorded in checkpoints; 'sp' defaults to eps 0, no predictor, partner = ego)."""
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
    """Environment steps to train for (one step = one joint action in one environment)."""
    num_envs: int = 30
    """Parallel environments (one engine batch)."""
    num_steps: int = 400
    """Steps per environment per rollout; batch = num_envs * num_steps."""
    epochs: int = 8
    """PPO epochs per update."""
    minibatches: int = 6
    """PPO minibatches per epoch."""
    lr: float = 1e-3
    """Adam learning rate of the policy."""
    adam_eps: float = 1e-5
    """Adam epsilon (both optimisers)."""
    gamma: float = 0.99
    """Discount."""
    gae_lambda: float = 0.98
    """GAE lambda."""
    clip: float = 0.05
    """PPO ratio clip."""
    clip_value: bool = False
    """Clip the value change to ``clip`` as baselines' ppo2 does. Off: with clip 0.05 the value head
    cannot follow returns of 20 per soup (cramped_room self-play stalled at a sparse return of ~55
    from 1.3M to 1.9M steps with the value loss stuck near 10)."""
    vf_coef: float = 0.01
    """Value-loss coefficient. The value head shares the conv trunk; at the public code's 1.0 (without
    value clipping) the value gradient swamps the trunk and the policy stays uniform (cramped_room SP:
    sparse 2 at 450k steps); at 0.01 it reached 77 at 850k (value clipping at 1.0: 45)."""
    ent_coef: float = 0.01
    """Entropy-bonus coefficient. The public code's 0.1 held cramped_room self-play at an entropy of ~1.66
    nats and a sparse return of ~86 from 1.0M to 1.26M steps; 0.01 passed 170 by 1.25M."""
    ent_anneal_steps: int = 0
    """Steps over which ent_coef anneals linearly to 0 (0: constant). At a constant 0.01 the cramped_room
    E3T policy kept ~1.1 nats of entropy to 5M steps, so a partner-action predictor cannot pass ~0.38
    accuracy against its eps = 0.5 mixture (``coord/partner_pred_ceiling``)."""
    max_grad_norm: float = 0.1
    """Gradient-norm clip (policy)."""
    shaping_horizon: int = 2_500_000
    """Steps over which the shaped-reward weight anneals linearly from 1 to 0."""
    eps: float = 0.5
    """Mixture-partner weight of the uniform policy (0 = the partner network alone)."""
    random_hold: float = 1.0
    """Mean length in steps of the partner's stretches (geometric): each stretch it either follows its
    network or repeats one uniform action, the latter with probability eps, so eps stays the share of
    random steps. 1 redraws every step: the paper's mixture. A partner that redraws every step mostly
    dithers in place; one that holds an action walks off and stands in the way, as a distracted person
    does (an experiment, ``agents/sweeps/e3t_counter_circuit_hold.toml``)."""
    partner_tau: float = 0.1
    """Soft-update rate of the partner copy after each update (1.0 = the partner is the ego)."""
    use_predictor: bool = True
    """Train the partner-prediction module and feed its prediction to the ego policy."""
    context_len: int = 5
    """k, the (observation, partner action) pairs the predictor reads."""
    pred_lr: float = 1e-3
    """Adam learning rate of the predictor."""
    pred_epochs: int = 4
    """Predictor epochs per update (the public code uses 8; 4 halves the module's cost, see bench train)."""
    pred_minibatches: int = 6
    """Predictor minibatches per epoch (each a set of whole environment columns)."""
    channels: int = 25
    """Conv channels (Table 4)."""
    hidden: int = 64
    """Fully connected width (Table 4)."""
    threads: int = 1
    """torch CPU threads (1: on a shared 2-core machine 2 threads ran 5-10x slower, see bench train)."""
    precision: str = "float32"
    """What the conv trunks compute in: 'float32', 'bfloat16' or 'auto' (bfloat16 where the CPU has it natively;
    ``agents.networks.set_precision``: only the convolutions; about 1.7-1.9x faster PPO updates on CPUs with
    AMX, several times slower on CPUs that emulate it). A machine setting, like threads."""
    checkpoint_minutes: float = 5.0
    """Minutes between checkpoints (one is always written at the end)."""

    @property
    def batch_size(self) -> int:
        return self.num_envs * self.num_steps

    @property
    def num_updates(self) -> int:
        return max(1, math.ceil(self.total_steps / self.batch_size))


def algorithm_defaults(algorithm: str) -> dict[str, Any]:
    """The config defaults that differ per algorithm."""
    if algorithm not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algorithm!r}; known: {', '.join(ALGORITHMS)}")
    if algorithm == "sp":
        return {"algorithm": "sp", "eps": 0.0, "use_predictor": False, "partner_tau": 1.0}
    return {"algorithm": "e3t"}


@dataclass
class TrainResult:
    checkpoint: Path
    """The final (or latest, if stopped early) policy checkpoint."""
    metrics: dict[str, float]
    """The last update's metrics."""
    history: list[dict[str, float]] = field(default_factory=list)
    """Every update's metrics from this call."""


def network_config(config: TrainConfig, layout: Layout) -> NetworkConfig:
    return NetworkConfig(in_channels=LOSSLESS_CHANNELS, height=layout.height, width=layout.width,
                         channels=config.channels, hidden=config.hidden, action_input=config.use_predictor,
                         context_len=config.context_len)


def random_partner_input(n: int, *, generator: torch.Generator) -> torch.Tensor:
    """The partner copy's 'predicted partner action': a softmax of Gaussian noise, fresh each step."""
    return torch.softmax(torch.randn(n, NUM_ACTIONS, generator=generator), dim=1)


def mixture_probs(partner_logits: torch.Tensor, *, eps: float) -> torch.Tensor:
    """pi_p = eps * uniform + (1 - eps) * softmax(partner_logits)."""
    return eps / NUM_ACTIONS + (1.0 - eps) * torch.softmax(partner_logits, dim=1)


def held_random_actions(network_probs: torch.Tensor, held: torch.Tensor, *, eps: float, hold: float,
                        generator: torch.Generator) -> torch.Tensor:
    """The ``random_hold`` partner's actions, updating ``held`` in place: (N,) the action of each game's
    current random stretch, -1 while it follows the network. A stretch ends with probability 1 / hold;
    the next is random with probability eps."""
    n = network_probs.shape[0]
    redraw = torch.rand(n, generator=generator) < 1.0 / hold
    random_stretch = torch.rand(n, generator=generator) < eps
    uniform = torch.randint(NUM_ACTIONS, (n,), generator=generator)
    held.copy_(torch.where(redraw, torch.where(random_stretch, uniform, -1), held))
    from_network = categorical_sample(network_probs, generator=generator)
    return torch.where(held >= 0, held, from_network)


def write_policy_checkpoint(path: Path, *, config: TrainConfig, policy_net: PolicyNet,
                            predictor: PartnerPredictor | None, steps: int, metrics: dict[str, float]) -> Path:
    tensors = {f"policy.{k}": v for k, v in policy_net.state_dict().items()}
    if predictor is not None:
        tensors.update({f"predictor.{k}": v for k, v in predictor.state_dict().items()})
    header = CheckpointHeader(
        algorithm=config.algorithm, layout=config.layout, encoding=LOSSLESS_VERSION,
        network={**policy_net.config.to_dict(), "predictor": predictor is not None}, rules=config.rules,
        seat_handling="both", steps=steps, metrics={k: _jsonable(v) for k, v in metrics.items()},
        config=dataclasses.asdict(config))
    return save_checkpoint(path, tensors=tensors, header=header)


def _jsonable(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


# ----------------------------------------------------------------------------------------------
# Training.


def train(config: TrainConfig, *, out: Path | str, resume: bool = False, progress: bool = True,
          max_updates: int | None = None) -> TrainResult:
    """Train (or resume) a run into ``out``; ``max_updates`` stops early after that many updates
    in this call, leaving a resumable run (used by tests and the benchmark)."""
    out = Path(out)
    if config.algorithm not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {config.algorithm!r}; known: {', '.join(ALGORITHMS)}")
    if config.random_hold < 1:
        raise ValueError(f"random_hold is a mean stretch length in steps, at least 1; got {config.random_hold}")
    config, saved = open_run(config, out, resume)
    torch.set_num_threads(config.threads)

    # --- environment ---------------------------------------------------------------------------
    layout = run_layout(config)
    engine = Engine(layout, rules=config.rules, horizon=config.horizon)  # type: ignore[arg-type]
    encoder = LosslessEncoder(engine)
    n, t_len, k = config.num_envs, config.num_steps, config.context_len
    obs_shape = encoder.shape
    env_ids = np.arange(n)
    seats = env_ids % 2  # the ego's player index in each environment: both seats are trained

    # --- networks ------------------------------------------------------------------------------
    generator = seed_everything(config.seed)
    net_config = network_config(config, layout)
    policy_net = PolicyNet(net_config)
    partner_net = PolicyNet(net_config)
    partner_net.load_state_dict(policy_net.state_dict())
    partner_is_ego = config.partner_tau >= 1.0  # self-play: one forward pass serves both seats
    optimizer = torch.optim.Adam(policy_net.parameters(), lr=config.lr, eps=config.adam_eps)
    predictor = PartnerPredictor(net_config) if config.use_predictor else None
    set_precision([policy_net, partner_net, *([predictor] if predictor is not None else [])], config.precision)
    pred_optimizer = (torch.optim.Adam(predictor.parameters(), lr=config.pred_lr, eps=config.adam_eps)
                      if predictor is not None else None)

    # --- state carried across updates (all of it saved for --resume) ---------------------------
    state = engine.reset(n)
    prefix_obs = torch.zeros((k, n, *obs_shape))  # the ego's views at the k steps before the rollout
    prefix_act = torch.full((k, n), -1, dtype=torch.long)  # the partner's actions at those steps
    held = torch.full((n,), -1, dtype=torch.long)  # the random_hold partner's stretch (-1: its network)
    ep_sparse = np.zeros(n)
    ep_shaped = np.zeros(n)
    global_step, update, wall_before = 0, 0, 0.0
    if saved is not None:
        policy_net.load_state_dict(saved["policy"])
        partner_net.load_state_dict(saved["partner"])
        optimizer.load_state_dict(saved["optimizer"])
        if predictor is not None and pred_optimizer is not None:
            predictor.load_state_dict(saved["predictor"])
            pred_optimizer.load_state_dict(saved["pred_optimizer"])
        generator.set_state(saved["generator"])
        state = State(*(a.numpy().copy() for a in saved["engine_state"]))
        prefix_obs, prefix_act = saved["prefix_obs"], saved["prefix_act"]
        held = saved.get("held", held)
        ep_sparse, ep_shaped = saved["ep_sparse"].numpy().copy(), saved["ep_shaped"].numpy().copy()
        global_step, update, wall_before = int(saved["global_step"]), int(saved["update"]), float(saved["wall"])

    buf = RolloutBuffer.allocate(num_steps=t_len, num_envs=n, obs_shape=obs_shape, extras={
        "pred": ((NUM_ACTIONS,), torch.float32),  # the predicted partner distribution the ego read
        "partner_actions": ((), torch.long),
        "timestep": ((), torch.long),  # the step's time within its episode (for history windows)
    })
    obs_np = np.empty((n, 2, *obs_shape), dtype=np.float32)
    metrics_path = out / "metrics.csv"
    if saved is not None:  # drop rows logged after the state we resume from (a run killed between saves)
        _truncate_csv(metrics_path, update)
    writer = _summary_writer(out / "tb", purge_step=global_step if saved is not None else None)
    history: list[dict[str, float]] = []
    start = time.perf_counter()
    last_save = start
    bar = _progress_bar(config, global_step) if progress else None
    updates_this_call = 0

    def save_resume() -> None:
        payload = {
            "policy": policy_net.state_dict(), "partner": partner_net.state_dict(),
            "optimizer": optimizer.state_dict(), "generator": generator.get_state(),
            "engine_state": [torch.from_numpy(a.copy()) for a in state.arrays()],
            "prefix_obs": prefix_obs, "prefix_act": prefix_act, "held": held,
            "ep_sparse": torch.from_numpy(ep_sparse), "ep_shaped": torch.from_numpy(ep_shaped),
            "global_step": global_step, "update": update, "wall": wall_before + time.perf_counter() - start,
        }
        if predictor is not None and pred_optimizer is not None:
            payload["predictor"] = predictor.state_dict()
            payload["pred_optimizer"] = pred_optimizer.state_dict()
        write_resume(out, payload)

    # The metrics of the last update logged (a resumed run that is already complete has no new ones).
    metrics: dict[str, float] = read_metrics(metrics_path)[-1] if saved is not None and metrics_path.exists() else {}
    stop = StopRequest()  # SIGTERM / Ctrl-C: finish the current update, save, and return (resumable)
    while (update < config.num_updates and (max_updates is None or updates_this_call < max_updates)
           and not stop.requested):
        t_update = time.perf_counter()
        timing = dict.fromkeys(("engine", "encode", "forward", "update_forward", "update_backward",
                                "pred_forward", "pred_backward"), 0.0)
        shaping = linear_schedule(global_step, start=1.0, end=0.0, horizon=config.shaping_horizon)
        ent_coef = (linear_schedule(global_step, start=config.ent_coef, end=0.0, horizon=config.ent_anneal_steps)
                    if config.ent_anneal_steps > 0 else config.ent_coef)
        finished_sparse: list[float] = []
        finished_shaped: list[float] = []
        pred_hits = 0
        pred_ceiling = 0.0  # sum over steps of the best any predictor could do: max_a pi_p(a)

        # --- rollout --------------------------------------------------------------------------
        with torch.no_grad():
            if predictor is not None:
                pad = predictor.pad_pair()
                ring = predictor.pair(predictor.embed(prefix_obs.flatten(0, 1)).view(k, n, -1),
                                      prefix_act).transpose(0, 1).contiguous()  # (N, k, E), oldest first
            for t in range(t_len):
                t0 = time.perf_counter()
                encoder.encode(state, out=obs_np)
                ego_obs = torch.from_numpy(obs_np[env_ids, seats])
                partner_obs = torch.from_numpy(obs_np[env_ids, 1 - seats])
                timestep = torch.from_numpy(state.timestep.astype(np.int64))
                t1 = time.perf_counter()
                timing["encode"] += t1 - t0
                if predictor is not None:
                    emb = predictor.embed(ego_obs)
                    valid = history_valid(timestep, k)
                    pred_logits = predictor.logits_from(emb, torch.where(valid.unsqueeze(-1), ring, pad))
                    pred = torch.softmax(pred_logits, dim=1)
                    partner_input: torch.Tensor | None = random_partner_input(n, generator=generator)
                else:
                    pred, partner_input = None, None
                if partner_is_ego and pred is None:
                    logits_both, values_both = policy_net(torch.cat([ego_obs, partner_obs]))
                    logits, value, partner_logits = logits_both[:n], values_both[:n], logits_both[n:]
                else:
                    logits, value = policy_net(ego_obs, pred)
                    partner_logits, _ = partner_net(partner_obs, partner_input)
                logp_all = torch.log_softmax(logits, dim=1)
                action = categorical_sample(logp_all.exp(), generator=generator)
                if config.random_hold > 1:
                    partner_action = held_random_actions(torch.softmax(partner_logits, dim=1), held, eps=config.eps,
                                                         hold=config.random_hold, generator=generator)
                    partner_probs = None  # it has a memory: no per-step distribution bounds a predictor
                else:
                    partner_probs = mixture_probs(partner_logits, eps=config.eps)
                    partner_action = categorical_sample(partner_probs, generator=generator)
                if predictor is not None:
                    pred_hits += int((pred_logits.argmax(dim=1) == partner_action).sum())
                    pred_ceiling += (float(partner_probs.max(dim=1).values.sum()) if partner_probs is not None
                                     else math.nan)
                    ring = torch.cat([ring[:, 1:], predictor.pair(emb, partner_action).unsqueeze(1)], dim=1)
                t2 = time.perf_counter()
                timing["forward"] += t2 - t1

                result, sparse, shaped = step_with_partner(engine, state, ego_action=action,
                                                           partner_action=partner_action, env_ids=env_ids, seats=seats)
                state = result.state
                held[torch.from_numpy(result.done)] = -1  # a random stretch does not run on into the next game
                timing["engine"] += time.perf_counter() - t2

                buf.obs[t] = ego_obs
                buf.actions[t] = action
                buf.logprobs[t] = logp_all.gather(1, action.unsqueeze(1)).squeeze(1)
                buf.values[t] = value
                buf.rewards[t] = torch.from_numpy((sparse + shaping * shaped).astype(np.float32))
                buf.dones[t] = torch.from_numpy(result.done.astype(np.float32))
                buf.extras["partner_actions"][t] = partner_action
                buf.extras["timestep"][t] = timestep
                if pred is not None:
                    buf.extras["pred"][t] = pred
                ep_sparse += sparse
                ep_shaped += shaped
                for i in np.flatnonzero(result.done):
                    finished_sparse.append(float(ep_sparse[i]))
                    finished_shaped.append(float(ep_shaped[i]))
                    ep_sparse[i] = 0.0
                    ep_shaped[i] = 0.0
            global_step += n * t_len

            # bootstrap value of the state after the rollout
            encoder.encode(state, out=obs_np)
            next_obs = torch.from_numpy(obs_np[env_ids, seats])
            if predictor is not None:
                next_valid = history_valid(torch.from_numpy(state.timestep.astype(np.int64)), k)
                next_pred = torch.softmax(predictor.logits_from(
                    predictor.embed(next_obs), torch.where(next_valid.unsqueeze(-1), ring, pad)), dim=1)
                _, next_value = policy_net(next_obs, next_pred)
            else:
                _, next_value = policy_net(next_obs)
            advantages, returns = compute_gae(rewards=buf.rewards, values=buf.values, dones=buf.dones,
                                              next_value=next_value, gamma=config.gamma, lam=config.gae_lambda)

        # --- PPO update of the ego ------------------------------------------------------------
        b_obs = buf.obs.flatten(0, 1)
        b_pred = buf.extras["pred"].flatten(0, 1)
        b_actions = buf.actions.flatten()
        b_logprobs = buf.logprobs.flatten()
        b_adv = advantages.flatten()
        b_returns = returns.flatten()
        b_values = buf.values.flatten()
        stats: dict[str, list[float]] = {"pg": [], "v": [], "ent": [], "kl": [], "clipfrac": []}
        for _epoch in range(config.epochs):
            for mb in minibatch_indices(config.batch_size, config.minibatches, generator=generator):
                t0 = time.perf_counter()
                logits, new_value = policy_net(b_obs[mb], b_pred[mb] if predictor is not None else None)
                logp_all = torch.log_softmax(logits, dim=1)
                new_logp = logp_all.gather(1, b_actions[mb].unsqueeze(1)).squeeze(1)
                entropy = -(logp_all.exp() * logp_all).sum(dim=1).mean()
                pg_loss, approx_kl, clipfrac = ppo_policy_loss(new_logprob=new_logp, old_logprob=b_logprobs[mb],
                                                               advantages=normalize(b_adv[mb]), clip=config.clip)
                v_loss = ppo_value_loss(new_value=new_value, old_value=b_values[mb], returns=b_returns[mb],
                                        clip=config.clip if config.clip_value else None)
                loss = pg_loss - ent_coef * entropy + config.vf_coef * v_loss
                t1 = time.perf_counter()
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(policy_net.parameters(), config.max_grad_norm)
                optimizer.step()
                timing["update_forward"] += t1 - t0
                timing["update_backward"] += time.perf_counter() - t1
                for name, tensor in (("pg", pg_loss), ("v", v_loss), ("ent", entropy), ("kl", approx_kl),
                                     ("clipfrac", clipfrac)):
                    stats[name].append(float(tensor.detach()))

        # --- partner-prediction module: cross-entropy on the partner's true actions -----------
        pred_losses: list[float] = []
        if predictor is not None and pred_optimizer is not None:
            full_obs = torch.cat([prefix_obs, buf.obs])  # (k + T, N, ...)
            full_act = torch.cat([prefix_act, buf.extras["partner_actions"]])
            ts = buf.extras["timestep"]
            for _epoch in range(config.pred_epochs):
                for cols in minibatch_indices(n, config.pred_minibatches, generator=generator):
                    t0 = time.perf_counter()
                    emb = predictor.embed(full_obs[:, cols].flatten(0, 1)).view(k + t_len, len(cols), -1)
                    pairs = predictor.pair(emb, full_act[:, cols])
                    windows = window_pairs(pairs, predictor.pad_pair(), ts[:, cols], k)
                    pred_logits = predictor.logits_from(emb[k:].flatten(0, 1), windows.flatten(0, 1))
                    pred_loss = F.cross_entropy(pred_logits, full_act[k:, cols].flatten())
                    t1 = time.perf_counter()
                    pred_optimizer.zero_grad(set_to_none=True)
                    pred_loss.backward()
                    pred_optimizer.step()
                    timing["pred_forward"] += t1 - t0
                    timing["pred_backward"] += time.perf_counter() - t1
                    pred_losses.append(float(pred_loss.detach()))

        soft_update(partner_net, policy_net, tau=config.partner_tau)
        prefix_obs = buf.obs[t_len - k:].clone() if t_len >= k else torch.cat([prefix_obs, buf.obs])[-k:].clone()
        prefix_act = torch.cat([prefix_act, buf.extras["partner_actions"]])[-k:].clone()
        update += 1
        updates_this_call += 1

        # --- log ------------------------------------------------------------------------------
        now = time.perf_counter()
        elapsed = now - t_update
        metrics = {
            "step": float(global_step), "update": float(update), "wall_s": wall_before + now - start,
            "charts/steps_per_s": config.batch_size / elapsed,
            "charts/sparse_return": float(np.mean(finished_sparse)) if finished_sparse else math.nan,
            "charts/shaped_return": float(np.mean(finished_shaped)) if finished_shaped else math.nan,
            "charts/episodes": float(len(finished_sparse)),
            "charts/shaping_weight": shaping,
            "charts/ent_coef": ent_coef,
            "coord/partner_pred_accuracy": pred_hits / config.batch_size if predictor is not None else math.nan,
            "coord/partner_pred_ceiling": pred_ceiling / config.batch_size if predictor is not None else math.nan,
            "coord/partner_pred_loss": float(np.mean(pred_losses)) if pred_losses else math.nan,
            "losses/policy_loss": float(np.mean(stats["pg"])), "losses/value_loss": float(np.mean(stats["v"])),
            "losses/entropy": float(np.mean(stats["ent"])), "losses/approx_kl": float(np.mean(stats["kl"])),
            "losses/clipfrac": float(np.mean(stats["clipfrac"])),
            **{f"time/{key}": val for key, val in timing.items()}, "time/update": elapsed,
        }
        history.append(metrics)
        append_csv(metrics_path, metrics)
        if writer is not None:
            for key, val in metrics.items():
                if key not in ("step", "update") and math.isfinite(val):
                    writer.add_scalar(key, val, global_step)
        if bar is not None:
            bar.update(config.batch_size)
            bar.set_postfix_str(_postfix(metrics))
        if now - last_save >= 60.0 * config.checkpoint_minutes:
            save_resume()
            write_policy_checkpoint(out / CHECKPOINT_FILE, config=config, policy_net=policy_net,
                                    predictor=predictor, steps=global_step, metrics=metrics)
            last_save = now

    stop.restore()
    if bar is not None:
        bar.close()
    if writer is not None:
        writer.close()
    save_resume()
    checkpoint = write_policy_checkpoint(out / CHECKPOINT_FILE, config=config, policy_net=policy_net,
                                         predictor=predictor, steps=global_step, metrics=metrics)
    if update >= config.num_updates:
        final_metrics = {**metrics, "wall_hours": metrics.get("wall_s", 0.0) / 3600.0}
        checkpoint = write_policy_checkpoint(out / FINAL_FILE, config=config, policy_net=policy_net,
                                             predictor=predictor, steps=global_step, metrics=final_metrics)
        try:
            plot_runs([out], out=out / "curves.png")
        except Exception as exc:  # a missing plotting backend must not lose a finished run
            warnings.warn(f"could not plot {out}: {exc}", stacklevel=2)
    return TrainResult(checkpoint=checkpoint, metrics=metrics, history=history)


class StopRequest:
    """Turns SIGTERM and SIGINT into a flag the training loop checks between updates."""

    def __init__(self) -> None:
        self.requested = False
        self._previous: dict[int, Any] = {}
        try:
            for sig in (signal.SIGTERM, signal.SIGINT):
                self._previous[sig] = signal.signal(sig, self._handle)
        except ValueError:  # not the main thread: no graceful stop, nothing else changes
            self._previous = {}

    def _handle(self, signum: int, frame: Any) -> None:
        if self.requested:  # a second signal stops at once
            raise KeyboardInterrupt
        self.requested = True

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def _summary_writer(path: Path, *, purge_step: int | None) -> Any:
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard is optional for a run; the CSV always has everything
        return None
    return SummaryWriter(str(path), purge_step=purge_step)


def _truncate_csv(path: Path, last_update: int) -> None:
    if not path.exists():
        return
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return
    col = rows[0].index("update")
    kept = [rows[0]] + [r for r in rows[1:] if float(r[col]) <= last_update]
    with path.open("w", newline="") as f:
        csv.writer(f).writerows(kept)


def _progress_bar(config: TrainConfig, initial: int) -> Any:
    from tqdm import tqdm

    total = config.num_updates * config.batch_size
    return tqdm(total=total, initial=min(initial, total), unit="step", unit_scale=True, dynamic_ncols=True,
                desc=f"{config.algorithm} {config.layout} s{config.seed}")


def _postfix(m: dict[str, float]) -> str:
    parts = [f"{m['charts/steps_per_s']:.0f} st/s", f"ret {m['charts/sparse_return']:.1f}",
             f"shaped {m['charts/shaped_return']:.1f}"]
    if math.isfinite(m["coord/partner_pred_accuracy"]):
        parts.append(f"acc {m['coord/partner_pred_accuracy']:.3f}/{m['coord/partner_pred_ceiling']:.3f}")
    return " ".join(parts)


def append_csv(path: Path, row: dict[str, float]) -> None:
    """Append one row; a run resumed by a newer version that logs more columns rewrites the file with
    the union of the columns (older rows get empty cells) instead of misaligning them."""
    header: list[str] = []
    if path.exists():
        with path.open(newline="") as f:
            header = next(csv.reader(f), [])
    if header and set(row) - set(header):
        with path.open(newline="") as f:
            rows = list(csv.DictReader(f))
        fields = header + [k for k in row if k not in header]
        with atomic_write(path) as tmp, tmp.open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=fields, restval="")
            w.writeheader()
            w.writerows(rows)
        header = fields
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=header or list(row), restval="")
        if not header:
            w.writeheader()
        w.writerow(row)


def read_metrics(path: Path) -> list[dict[str, float]]:
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    return [{k: float(v) if v not in ("", "nan") else math.nan for k, v in row.items()} for row in rows]


def plot_runs(runs: Sequence[Path], *, out: Path) -> None:
    """A PNG with sparse return and partner-prediction accuracy against steps, one line per run (a run
    folder holding metrics.csv, or a metrics CSV itself, as shipped under agents/checkpoints/metrics/)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_ret, ax_acc) = plt.subplots(1, 2, figsize=(11, 4))
    for run in map(Path, runs):
        rows = read_metrics(run if run.is_file() else run / "metrics.csv")
        label = run.stem if run.is_file() else run.name
        steps = np.array([r["step"] for r in rows])
        ret = np.array([r["charts/sparse_return"] for r in rows])
        acc = np.array([r.get("coord/partner_pred_accuracy", math.nan) for r in rows])
        ceiling = np.array([r.get("coord/partner_pred_ceiling", math.nan) for r in rows])
        (line,) = ax_ret.plot(steps, ret, label=label)
        if np.isfinite(acc).any():
            ax_acc.plot(steps, acc, label=label, color=line.get_color())
        if np.isfinite(ceiling).any():  # the best any predictor could do against that partner
            ax_acc.plot(steps, ceiling, ls="--", lw=0.8, color=line.get_color(), label=f"{label}: ceiling")
    ax_ret.set(xlabel="environment steps", ylabel="sparse return per 400-step episode", title="training return")
    ax_acc.set(xlabel="environment steps", ylabel="accuracy", title="partner-prediction accuracy", ylim=(0, 1))
    ax_acc.axhline(1 / NUM_ACTIONS, color="gray", ls=":", label="uniform guess")
    for ax in (ax_ret, ax_acc):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


# ----------------------------------------------------------------------------------------------
# Shipping a finished run's checkpoint (small, committed) with a manifest entry.

SHIPPED_DIR = Path(__file__).with_name("checkpoints")
METRICS_DIR = "metrics"


def ship_run(run: Path, *, name: str, directory: Path = SHIPPED_DIR, partial: Path | None = None) -> Path:
    """Copy a run's final checkpoint to ``directory/<name>.safetensors`` (and its metrics.csv to
    ``directory/metrics/<name>.csv``) and record it in the manifest (name, algorithm, layout, seed,
    steps, metrics, sha256); a run that has not finished ships its latest checkpoint and resume state
    to ``partial/<name>/`` instead (``partial`` defaults to ``directory/partial``, where a sweep
    resumes from; while a finished agent of that name is shipped, its manifest entry is left alone:
    the run is retraining it)."""
    import os
    import shutil

    from agents.checkpoint import file_sha256, read_header

    run = Path(run)
    partial = directory / "partial" if partial is None else Path(partial)
    final = run / FINAL_FILE
    if final.is_file():
        dest = _copy_agent(final, run / "metrics.csv", directory=directory, name=name)
        shutil.rmtree(partial / name, ignore_errors=True)  # superseded by the finished run
    else:  # everything the run needs to resume (MEP's stage 1 has no checkpoint yet, but pool snapshots)
        dest_dir = partial / name
        if dest_dir.resolve() != run.resolve():  # a run resumed in place is already there
            shutil.rmtree(dest_dir, ignore_errors=True)
            shutil.copytree(run, dest_dir, ignore=shutil.ignore_patterns("tb", "*.tmp"))
        dest = dest_dir / CHECKPOINT_FILE
        if (directory / f"{name}.safetensors").is_file():
            return dest  # a retrain in progress (sweep --retrain): the manifest goes on describing the agent in use
    if dest.is_file():
        header = read_header(dest)
        entry = {"name": name, "file": os.path.relpath(dest, directory), "algorithm": header.algorithm,
                 "layout": header.layout, "seed": header.config.get("seed"), "steps": header.steps,
                 "finished": final.is_file(), "metrics": header.metrics, "sha256": file_sha256(dest)}
    else:
        config = json.loads((run / "config.json").read_text())
        dest = dest_dir / RESUME_FILE
        entry = {"name": name, "file": os.path.relpath(dest, directory), "algorithm": config.get("algorithm"),
                 "layout": config.get("layout"), "seed": config.get("seed"), "steps": None, "finished": False,
                 "metrics": {}, "sha256": file_sha256(dest)}
    _record_in_manifest(directory, [entry])
    return dest


def _record_in_manifest(directory: Path, new_entries: list[dict[str, Any]], *, remove: Sequence[str] = ()) -> None:
    """Add or replace entries of ``directory``'s manifest by name (and drop those named in ``remove``),
    under a lock and atomically."""
    manifest = directory / MANIFEST_NAME
    directory.mkdir(parents=True, exist_ok=True)  # stopped state may lie outside it
    with (directory / ".manifest.lock").open("w") as lock:  # two sweeps may ship at the same moment
        fcntl.flock(lock, fcntl.LOCK_EX)
        entries = manifest_entries(directory)
        entries.update((e["name"], e) for e in new_entries)
        for name in remove:
            entries.pop(name, None)
        with atomic_write(manifest) as tmp:
            tmp.write_text(json.dumps({"models": [entries[k] for k in sorted(entries)]}, indent=2) + "\n")


def adopt_agents(source: Path, names: Sequence[str], *, directory: Path = SHIPPED_DIR,
                 keep_replaced: Path | None = None, retire: Sequence[str] = ()) -> list[Path]:
    """Copy finished agents that an experiment sweep shipped to ``source`` (its checkpoints, curves
    and manifest entries) into ``directory``, replacing the agents of those names there; with
    ``keep_replaced``, the agents replaced are first copied there the same way (file, curves, entry),
    so that the results they gave stay reproducible. ``retire`` names agents of ``directory`` that the
    adopted ones supersede under other names (another eps, say): they are kept the same way (so
    ``keep_replaced`` is required), then removed from ``directory``, so that the study and Table 2
    stop counting them.

    Why: an experiment's run folders stay on the machine that trained them, but what it shipped is
    committed, so adopting its agents into the study must work from the shipped folder alone. Every
    name is checked (listed in the manifest, finished, file present, sha256 as recorded; not yet in
    ``keep_replaced``) before anything is copied, so a bad name leaves both folders as they were."""
    import os

    from agents.checkpoint import file_sha256

    source, directory = Path(source), Path(directory)
    manifest = source / MANIFEST_NAME
    if not manifest.is_file():
        raise FileNotFoundError(f"{source} has no {MANIFEST_NAME}: give the folder an experiment sweep shipped to")
    entries = manifest_entries(source)
    if not names:
        raise ValueError(f"name the agents to adopt; {manifest} lists: {', '.join(sorted(entries))}")
    if source.resolve() == directory.resolve():
        raise ValueError(f"{source} is the destination itself")
    keep = Path(keep_replaced) if keep_replaced is not None else None
    if keep is not None and keep.resolve() in (source.resolve(), directory.resolve()):
        raise ValueError(f"keep the replaced agents in a folder other than {source} and {directory}")
    current = manifest_entries(directory) if retire else {}
    if retire:
        if keep is None:
            raise ValueError("retiring agents needs --keep-replaced DIR, the folder that keeps them")
        for name in retire:
            if name in names:
                raise ValueError(f"{name} is both adopted and retired")
            if name not in current:
                raise ValueError(f"{directory / MANIFEST_NAME} has no agent {name!r} to retire; "
                                 f"it lists: {', '.join(sorted(current))}")
    adopted = []
    for name in names:
        if name not in entries:
            raise ValueError(f"{manifest} has no agent {name!r}; it lists: {', '.join(sorted(entries))}")
        entry = entries[name]
        file = source / entry["file"]
        if not entry.get("finished"):
            raise ValueError(f"{name} in {manifest} is not finished (only finished agents are adopted)")
        if not file.is_file():
            raise FileNotFoundError(f"{file} (listed for {name} in {manifest}) is missing")
        if file_sha256(file) != entry["sha256"]:
            raise ValueError(f"{file} does not match the sha256 {manifest} records for {name}")
        adopted.append(entry)
    if keep is not None and (replaced := _agents_replaced(directory, [*names, *retire], keep)):
        for entry in replaced:
            _copy_agent(directory / entry["file"], directory / METRICS_DIR / f"{entry['name']}.csv",
                        directory=keep, name=entry["name"])
        _record_in_manifest(keep, replaced)
    dests = []
    for entry in adopted:
        name = entry["name"]
        dest = _copy_agent(source / entry["file"], source / METRICS_DIR / f"{name}.csv", directory=directory, name=name)
        entry.update(file=dest.name, adopted_from=os.path.relpath(source, directory))
        dests.append(dest)
    _record_in_manifest(directory, adopted, remove=retire)
    for name in retire:  # kept in keep_replaced above; the manifest no longer lists them
        (directory / current[name]["file"]).unlink(missing_ok=True)
        (directory / METRICS_DIR / f"{name}.csv").unlink(missing_ok=True)
    return dests


def _agents_replaced(directory: Path, names: Sequence[str], keep: Path) -> list[dict[str, Any]]:
    """The manifest entries of ``directory`` that adopting ``names`` replaces, checked to be keepable:
    each file present and ``keep`` not yet holding an agent of that name (an earlier archive stays)."""
    manifest = directory / MANIFEST_NAME
    current, already = manifest_entries(directory), manifest_entries(keep)
    replaced = []
    for name in names:
        if name not in current:
            continue
        if name in already or (keep / f"{name}.safetensors").exists():
            raise ValueError(f"{keep} already keeps an agent {name!r}; choose another folder for the replaced ones")
        if not (directory / current[name]["file"]).is_file():
            raise FileNotFoundError(f"{directory / current[name]['file']} (listed for {name} in {manifest}) is missing")
        replaced.append(dict(current[name]))
    return replaced


def _copy_agent(checkpoint: Path, curves: Path, *, directory: Path, name: str) -> Path:
    """Copy a checkpoint to ``directory/<name>.safetensors`` and, where it exists, its metrics CSV
    (the training curves `python -m agents figures` draws) to ``directory/metrics/<name>.csv``."""
    import shutil

    dest = directory / f"{name}.safetensors"
    directory.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(checkpoint, dest)
    if curves.is_file():
        (directory / METRICS_DIR).mkdir(exist_ok=True)
        shutil.copyfile(curves, directory / METRICS_DIR / f"{name}.csv")
    return dest


# ----------------------------------------------------------------------------------------------
# Benchmark.


def bench_train(*, layout: str = "cramped_room", updates: int = 2, threads: int = 1,
                algorithms: Sequence[str] = ("sp", "e3t"), precisions: Sequence[str] = ("float32",),
                target_steps: int = 5_000_000) -> dict[str, float]:
    """Whole-loop env steps/s per algorithm and precision (after one warm-up update) and where the
    time goes; a precision other than float32 also prints its speed-up over float32 from this run.
    Keys: 'sp', 'e3t' (float32), 'sp/bfloat16', ..."""
    results: dict[str, float] = {}
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} cores")
    for algorithm in algorithms:
        for precision in precisions:
            config = TrainConfig(**{**algorithm_defaults(algorithm), "layout": layout, "threads": threads,
                                    "precision": precision, "total_steps": 10**9, "checkpoint_minutes": 1e9})
            with tempfile.TemporaryDirectory() as tmp:
                res = train(config, out=Path(tmp) / "run", progress=False, max_updates=updates + 1)
            timed = res.history[1:]
            seconds = sum(m["time/update"] for m in timed)
            rate = len(timed) * config.batch_size / seconds
            key = algorithm if precision == "float32" else f"{algorithm}/{precision}"
            results[key] = rate
            versus = f", {rate / results[algorithm]:.2f}x float32" if key != algorithm and algorithm in results else ""
            print(f"{algorithm:>4} on {layout} ({precision}): {rate:,.0f} env steps/s over {len(timed)} updates of "
                  f"{config.batch_size} steps ({threads} threads){versus}; 5e6 steps -> "
                  f"{target_steps / rate / 60:.1f} min projected")
            parts = ("engine", "encode", "forward", "update_forward", "update_backward", "pred_forward",
                     "pred_backward")
            total = {p: sum(m[f"time/{p}"] for m in timed) for p in parts}
            other = seconds - sum(total.values())
            names = {"engine": "engine step", "encode": "encoding", "forward": "rollout forward (act)",
                     "update_forward": "PPO forward", "update_backward": "PPO backward + Adam",
                     "pred_forward": "predictor forward", "pred_backward": "predictor backward + Adam"}
            steps = len(timed) * config.batch_size
            for p in parts:
                if total[p] > 0:
                    print(f"      {names[p]:<28} {total[p] / seconds:6.1%}  ({1e6 * total[p] / steps:6.1f} us/step)")
            print(f"      {'other (GAE, copies, logging)':<28} {other / seconds:6.1%}")
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return results
