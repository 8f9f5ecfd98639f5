"""A population of PPO policies trained together on one engine batch: MEP stage 1, FCP's partners, PBT.

Member k owns ``num_envs`` environments (one contiguous block of the batch) and is trained on its
own seat there; the ego seat alternates by environment, so every member plays both seats. The
other seat is played by the environment's *partner*, fixed for the episode:

- ``partner_mode="self"``: the member itself (self-play; N independent self-play runs when the
  entropy bonus is off, which is how FCP trains its partners);
- ``partner_mode="population"``: a member drawn uniformly from the population at every episode
  start (PBT, as human_aware_rl pairs each agent with the others).

With ``entropy_coef`` > 0 (MEP stage 1), every member's reward gets the population-entropy bonus
``entropy_coef * -log(mean over members j of pi_j(a_t | s_t))`` for the action it took, so each
step every member is also run on every other member's observations (N forward passes of the
whole batch instead of one block each).

Snapshots of every member are written at chosen updates into ``pool/`` (update 0 = the initial
weights); they are the partner pool of MEP stage 2 and FCP. An ``after_update`` callback sees
the population after each update and may change it (PBT's exploit/explore); what it returns is
logged. Run state lives in ``resume.pt`` under ``stage = "population"``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agents.baselines import (
    LOSS_NAMES,
    TIMING_PARTS,
    BaselineConfig,
    initial_hypers,
    plain_network_config,
    ppo_update,
    progress_bar,
    write_plain_checkpoint,
)
from agents.e3t import StopRequest, append_csv
from agents.networks import PolicyNet, set_precision
from agents.overcooked.encoding import LosslessEncoder
from agents.overcooked.engine import NUM_ACTIONS, Engine, State
from agents.overcooked.layouts import Layout
from agents.population import population_entropy_bonus
from agents.ppo import (
    RolloutBuffer,
    categorical_sample,
    compute_gae,
    linear_schedule,
    seed_everything,
    step_with_partner,
)
from agents.run_folder import RESUME_FILE, run_layout, save_resume

STAGE = "population"
POOL_DIR = "pool"
PARTNER_MODES = ("self", "population")


@dataclass
class Population:
    """The trained members and what the loop knows about them (what ``after_update`` may change)."""

    nets: list[PolicyNet]
    optimizers: list[torch.optim.Adam]
    hypers: list[dict[str, float]]
    """Each member's own lr, ent_coef, clip, gae_lambda, vf_coef."""
    recent_returns: list[list[float]] = field(default_factory=list)
    """Sparse returns of each member's episodes finished since the callback last cleared them."""

    @property
    def size(self) -> int:
        return len(self.nets)


AfterUpdate = Callable[[Population, int, torch.Generator], dict[str, float]]


@dataclass
class PopulationResult:
    population: Population
    snapshots: list[Path]
    """Every snapshot written so far (member-major, oldest first)."""
    history: list[dict[str, float]]
    """Every update's metrics from this call."""
    done: bool
    """All updates of the stage are complete."""
    wall_s: float
    """Training seconds of the stage so far (across resumes)."""


def snapshot_updates(fractions: str, num_updates: int) -> list[int]:
    """Updates after which snapshots are taken, from comma-separated fractions of training ('0' = initial)."""
    updates = set()
    for part in fractions.split(","):
        if part.strip():
            frac = float(part)
            if not 0.0 <= frac <= 1.0:
                raise ValueError(f"snapshot fractions must lie in [0, 1], got {frac}")
            updates.add(0 if frac == 0.0 else max(1, round(frac * num_updates)))
    return sorted(updates)


def snapshot_path(out: Path, member: int, update: int) -> Path:
    return out / POOL_DIR / f"member{member}_u{update:05d}.safetensors"


def initial_member_nets(config: BaselineConfig, layout: Layout, size: int) -> list[PolicyNet]:
    """The members' weights before training: a function of ``config.seed`` alone (torch's global generator
    seeded with it, then one ``PolicyNet`` per member), so the initial snapshots can be rebuilt."""
    torch.manual_seed(config.seed)
    net_config = plain_network_config(config, layout)
    return [PolicyNet(net_config) for _ in range(size)]


def write_snapshot(out: Path, *, config: BaselineConfig, net: PolicyNet, member: int, update: int,
                   metrics: dict[str, float]) -> Path:
    return write_plain_checkpoint(snapshot_path(out, member, update), config=config, net=net,
                                  steps=update * config.batch_size, metrics={**metrics, "member": float(member)})


def restore_initial_snapshots(out: Path, config: BaselineConfig, snapshots: Sequence[Path],
                              population: int) -> list[Path]:
    """Rebuild the initial-weight snapshots (update 0) among ``snapshots`` that ``out`` lacks; returns them.

    Why: they are derivable from the seed (``initial_member_nets``), so the committed archives of
    finished runs leave them out. The global generators are left as they were."""
    missing = {k: path for k in range(population)
               if (path := snapshot_path(out, k, 0)) in set(snapshots) and not path.is_file()}
    if not missing:
        return []
    with torch.random.fork_rng(devices=[]):
        nets = initial_member_nets(config, run_layout(config), population)
    for k in missing:
        write_snapshot(out, config=config, net=nets[k], member=k, update=0, metrics={})
    return list(missing.values())


def member_blocks(size: int, envs_per_member: int) -> list[slice]:
    """Member k owns environments k * envs_per_member .. (k + 1) * envs_per_member - 1."""
    return [slice(k * envs_per_member, (k + 1) * envs_per_member) for k in range(size)]


@torch.no_grad()
def act_population(nets: Sequence[PolicyNet], *, ego_obs: torch.Tensor, partner_obs: torch.Tensor,
                   partner: np.ndarray, envs_per_member: int, entropy_coef: float,
                   generator: torch.Generator) -> tuple[torch.Tensor, ...]:
    """One step of the population: each member acts in its own environments' ego seat, and as the
    partner wherever ``partner`` names it.

    ``ego_obs`` and ``partner_obs`` are (E, C, H, W) views of the ego and partner seats. Returns the
    ego actions, their log-probabilities, the ego values, the partner actions and the
    population-entropy bonus of the ego actions (all (E,); the bonus is zero when ``entropy_coef``
    is 0, and otherwise needs every member on every ego observation).
    """
    size, num_envs = len(nets), len(ego_obs)
    blocks = member_blocks(size, envs_per_member)
    ego_logits = torch.empty((num_envs, NUM_ACTIONS))
    value = torch.empty(num_envs)
    partner_logits = torch.empty((num_envs, NUM_ACTIONS))
    member_logp = torch.empty((size, num_envs, NUM_ACTIONS)) if entropy_coef > 0 else None
    for k, net in enumerate(nets):
        plays = np.flatnonzero(partner == k)
        mine = ego_obs if member_logp is not None else ego_obs[blocks[k]]
        logits, values = net(torch.cat([mine, partner_obs[plays]]))
        m = len(mine)
        if member_logp is not None:
            member_logp[k] = torch.log_softmax(logits[:m], dim=1)
            ego_logits[blocks[k]], value[blocks[k]] = logits[blocks[k]], values[blocks[k]]
        else:
            ego_logits[blocks[k]], value[blocks[k]] = logits[:m], values[:m]
        partner_logits[plays] = logits[m:]
    logp_all = torch.log_softmax(ego_logits, dim=1)
    action = categorical_sample(logp_all.exp(), generator=generator)
    partner_action = categorical_sample(torch.softmax(partner_logits, dim=1), generator=generator)
    if member_logp is not None:
        taken = member_logp.gather(2, action.view(1, -1, 1).expand(size, -1, 1)).squeeze(2).exp()
        bonus = population_entropy_bonus(taken, coef=entropy_coef)
    else:
        bonus = torch.zeros(num_envs)
    return action, logp_all.gather(1, action.unsqueeze(1)).squeeze(1), value, partner_action, bonus


def train_population(config: BaselineConfig, *, out: Path, population: int, entropy_coef: float = 0.0,
                     partner_mode: str = "self", snapshots_at: Sequence[int] = (),
                     saved: dict[str, Any] | None = None, progress: bool = True, max_updates: int | None = None,
                     after_update: AfterUpdate | None = None, metrics_file: str = "population_metrics.csv",
                     ) -> PopulationResult:
    """Train (or continue, from ``saved``) ``population`` members for ``config.num_updates`` updates each."""
    if partner_mode not in PARTNER_MODES:
        raise ValueError(f"partner_mode must be one of {PARTNER_MODES}, got {partner_mode!r}")
    if saved is not None and saved.get("stage") != STAGE:
        raise ValueError(f"{out / RESUME_FILE} holds stage {saved.get('stage')!r}, not {STAGE!r}")
    torch.set_num_threads(config.threads)

    # --- environment: member k owns environments k*n .. (k+1)*n - 1 ------------------------------
    layout = run_layout(config)
    engine = Engine(layout, rules=config.rules, horizon=config.horizon)  # type: ignore[arg-type]
    encoder = LosslessEncoder(engine)
    size, n, t_len = population, config.num_envs, config.num_steps
    num_envs = size * n
    env_ids = np.arange(num_envs)
    owner = env_ids // n
    seats = env_ids % 2
    blocks = member_blocks(size, n)

    # --- networks ------------------------------------------------------------------------------
    generator = seed_everything(config.seed)
    nets = initial_member_nets(config, layout, size)
    set_precision(nets, config.precision)
    optimizers = [torch.optim.Adam(net.parameters(), lr=config.lr, eps=config.adam_eps) for net in nets]
    pop = Population(nets=nets, optimizers=optimizers, hypers=[initial_hypers(config) for _ in range(size)],
                     recent_returns=[[] for _ in range(size)])

    def draw_partners(count: int) -> np.ndarray:
        return torch.randint(size, (count,), generator=generator).numpy()

    state = engine.reset(num_envs)
    partner = owner.copy() if partner_mode == "self" else draw_partners(num_envs)
    ep_sparse = np.zeros(num_envs)
    ep_shaped = np.zeros(num_envs)
    update, wall_before = 0, 0.0
    snapshots: list[Path] = []
    if saved is not None:
        for k in range(size):
            nets[k].load_state_dict(saved["nets"][k])
            optimizers[k].load_state_dict(saved["optimizers"][k])
        pop.hypers = [dict(h) for h in saved["hypers"]]
        pop.recent_returns = [list(r) for r in saved["recent_returns"]]
        generator.set_state(saved["generator"])
        state = State(*(a.numpy().copy() for a in saved["engine_state"]))
        partner = saved["partner"].numpy().copy()
        ep_sparse, ep_shaped = saved["ep_sparse"].numpy().copy(), saved["ep_shaped"].numpy().copy()
        update, wall_before = int(saved["update"]), float(saved["wall"])
        snapshots = [out / p for p in saved["snapshots"]]

    buf = RolloutBuffer.allocate(num_steps=t_len, num_envs=num_envs, obs_shape=encoder.shape)
    obs_np = np.empty((num_envs, 2, *encoder.shape), dtype=np.float32)
    start = time.perf_counter()
    last_save = start
    history: list[dict[str, float]] = []
    bar = (progress_bar(total=config.num_updates * config.batch_size * size, initial=update * config.batch_size * size,
                        desc=f"{config.algorithm} population {config.layout} s{config.seed}") if progress else None)

    def take_snapshots(metrics: dict[str, float]) -> None:
        if update in snapshots_at:
            for k in range(size):
                path = write_snapshot(out, config=config, net=nets[k], member=k, update=update, metrics=metrics)
                if path not in snapshots:
                    snapshots.append(path)

    def save() -> None:
        save_resume(out, {
            "stage": STAGE, "nets": [net.state_dict() for net in nets],
            "optimizers": [opt.state_dict() for opt in optimizers], "hypers": pop.hypers,
            "recent_returns": pop.recent_returns, "generator": generator.get_state(),
            "engine_state": [torch.from_numpy(a.copy()) for a in state.arrays()],
            "partner": torch.from_numpy(partner.copy()), "ep_sparse": torch.from_numpy(ep_sparse),
            "ep_shaped": torch.from_numpy(ep_shaped), "update": update, "done": update >= config.num_updates,
            "wall": wall_before + time.perf_counter() - start,
            "snapshots": [str(p.relative_to(out)) for p in snapshots],
        })

    if saved is None:
        take_snapshots({})
    updates_this_call = 0
    stop = StopRequest()  # SIGTERM / Ctrl-C: finish the current update, save, and return (resumable)
    while (update < config.num_updates and (max_updates is None or updates_this_call < max_updates)
           and not stop.requested):
        t_update = time.perf_counter()
        timing = dict.fromkeys(TIMING_PARTS, 0.0)
        shaping = linear_schedule(update * config.batch_size, start=1.0, end=0.0, horizon=config.shaping_horizon)
        finished: list[list[float]] = [[] for _ in range(size)]
        bonus_sum = 0.0

        # --- rollout --------------------------------------------------------------------------
        with torch.no_grad():
            for t in range(t_len):
                t0 = time.perf_counter()
                encoder.encode(state, out=obs_np)
                ego_obs = torch.from_numpy(obs_np[env_ids, seats])
                partner_obs = torch.from_numpy(obs_np[env_ids, 1 - seats])
                t1 = time.perf_counter()
                timing["encode"] += t1 - t0
                action, logprob, value, partner_action, bonus = act_population(
                    nets, ego_obs=ego_obs, partner_obs=partner_obs, partner=partner, envs_per_member=n,
                    entropy_coef=entropy_coef, generator=generator)
                if entropy_coef > 0:
                    bonus_sum += float(bonus.sum())
                t2 = time.perf_counter()
                timing["forward"] += t2 - t1

                result, sparse, shaped = step_with_partner(engine, state, ego_action=action,
                                                           partner_action=partner_action, env_ids=env_ids, seats=seats)
                state = result.state
                timing["engine"] += time.perf_counter() - t2

                buf.obs[t] = ego_obs
                buf.actions[t] = action
                buf.logprobs[t] = logprob
                buf.values[t] = value
                buf.rewards[t] = torch.from_numpy((sparse + shaping * shaped).astype(np.float32)) + bonus
                buf.dones[t] = torch.from_numpy(result.done.astype(np.float32))
                ep_sparse += sparse
                ep_shaped += shaped
                done_envs = np.flatnonzero(result.done)
                for i in done_envs:
                    finished[owner[i]].append(float(ep_sparse[i]))
                    ep_sparse[i] = 0.0
                    ep_shaped[i] = 0.0
                if partner_mode == "population" and len(done_envs):
                    partner[done_envs] = draw_partners(len(done_envs))

            encoder.encode(state, out=obs_np)
            next_obs = torch.from_numpy(obs_np[env_ids, seats])
            next_value = torch.cat([nets[k](next_obs[blocks[k]])[1] for k in range(size)])

        # --- PPO update of each member on its own environments --------------------------------
        losses: dict[str, list[float]] = {key: [] for key in LOSS_NAMES}
        for k in range(size):
            b = blocks[k]
            advantages, returns = compute_gae(rewards=buf.rewards[:, b], values=buf.values[:, b],
                                              dones=buf.dones[:, b], next_value=next_value[b], gamma=config.gamma,
                                              lam=pop.hypers[k]["gae_lambda"])
            stats = ppo_update(nets[k], optimizers[k], obs=buf.obs[:, b].flatten(0, 1),
                               actions=buf.actions[:, b].flatten(), logprobs=buf.logprobs[:, b].flatten(),
                               values=buf.values[:, b].flatten(), advantages=advantages.flatten(),
                               returns=returns.flatten(), hypers=pop.hypers[k], config=config, generator=generator,
                               timing=timing)
            for key, val in stats.items():
                losses[key].append(val)
            pop.recent_returns[k].extend(finished[k])
        update += 1
        updates_this_call += 1
        extra = after_update(pop, update, generator) if after_update is not None else {}

        # --- log ------------------------------------------------------------------------------
        now = time.perf_counter()
        elapsed = now - t_update
        member_returns = [float(np.mean(f)) if f else math.nan for f in finished]
        metrics = {
            "step": float(update * config.batch_size), "update": float(update), "wall_s": wall_before + now - start,
            "charts/steps_per_s": size * config.batch_size / elapsed,
            "charts/sparse_return": float(np.nanmean(member_returns)) if any(finished) else math.nan,
            "charts/shaping_weight": shaping,
            "mep/entropy_bonus": bonus_sum / (t_len * num_envs),
            **{f"member{k}/sparse_return": r for k, r in enumerate(member_returns)},
            **{name: float(np.mean(losses[key])) for key, name in LOSS_NAMES.items()},
            **extra,
            **{f"time/{key}": val for key, val in timing.items()}, "time/update": elapsed,
        }
        history.append(metrics)
        append_csv(out / metrics_file, metrics)
        take_snapshots(metrics)
        if bar is not None:
            bar.update(size * config.batch_size)
            bar.set_postfix_str(f"{metrics['charts/steps_per_s']:.0f} st/s ret {metrics['charts/sparse_return']:.1f}")
        if now - last_save >= 60.0 * config.checkpoint_minutes:
            save()
            last_save = now

    stop.restore()
    if bar is not None:
        bar.close()
    save()
    return PopulationResult(population=pop, snapshots=snapshots, history=history,
                            done=update >= config.num_updates, wall_s=wall_before + time.perf_counter() - start)
