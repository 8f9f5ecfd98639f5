"""An ego policy trained with PPO against a pool of frozen partners: MEP stage 2 and FCP's best response.

Each environment's partner is drawn from the pool when its episode starts and stays for the whole
episode. The draw is MEP's prioritised sampling, ``agents.population.prioritized_probs``: the
probability of partner i is proportional to rank(1 / R_i)^alpha, R_i being the ego's mean sparse
return over its last ``return_window`` episodes with partner i (the partner the ego does worst with
has the highest rank). A partner the ego has not played yet counts as the worst. ``alpha = 0`` draws
uniformly (FCP). The ego plays seat 0 in the even environments and seat 1 in the odd ones; the
partners act by sampling their own policies; each step runs each partner in use once, on the
environments it plays in.

Run state lives in ``resume.pt`` under ``stage = "ego"``; the run folder gets ``metrics.csv``,
``checkpoint.safetensors`` (latest ego) and, when complete, ``final.safetensors``.

Halfway through its steps the ego warns about every partner its last ``return_window`` games with
all returned 0. Each of MEP's three stalled shipped egos (coordination_ring seeds 1 and 2,
counter_circuit seed 2) had such partners then, and no other shipped ego did; two never scored with
them afterwards and one did late (docs/results/mep_ego_collapse.md).
MEP's ``--ego-shaping-hold`` keys the end of the ego's shaped reward to the same sign.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agents.baselines import (
    CHECKPOINT_FILE,
    FINAL_FILE,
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
from agents.overcooked.engine import Engine, State
from agents.population import prioritized_probs
from agents.ppo import (
    RolloutBuffer,
    categorical_sample,
    compute_gae,
    linear_schedule,
    seed_everything,
    step_with_partner,
)
from agents.run_folder import RESUME_FILE, run_layout, save_resume

STAGE = "ego"


class PartnerReturns:
    """The ego's last ``window`` sparse returns with each partner, and the sampling probabilities they give."""

    def __init__(self, num_partners: int, window: int) -> None:
        self.returns = torch.full((num_partners, window), math.nan, dtype=torch.float64)
        self.count = torch.zeros(num_partners, dtype=torch.long)

    def add(self, partner: int, value: float) -> None:
        self.returns[partner, int(self.count[partner]) % self.returns.shape[1]] = value
        self.count[partner] += 1

    def means(self) -> np.ndarray:
        """Mean recent return per partner; -inf for a partner not played yet (it ranks as the worst)."""
        played = self.count > 0
        means = torch.full((len(self.count),), -math.inf, dtype=torch.float64)
        means[played] = self.returns[played].nanmean(dim=1)
        return means.numpy()

    def probs(self, alpha: float) -> np.ndarray:
        return prioritized_probs(self.means(), alpha=alpha)

    def scoreless(self) -> list[int]:
        """The partners whose last ``window`` games all returned 0 (a partner with fewer games is not one)."""
        full = self.count >= self.returns.shape[1]
        return torch.nonzero(full & (self.returns == 0).all(dim=1)).flatten().tolist()

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {"returns": self.returns.clone(), "count": self.count.clone()}

    def load_state_dict(self, saved: dict[str, torch.Tensor]) -> None:
        self.returns, self.count = saved["returns"].clone(), saved["count"].clone()


@dataclass
class EgoResult:
    checkpoint: Path
    """``final.safetensors`` when complete, else the latest ``checkpoint.safetensors``."""
    metrics: dict[str, float]
    """The last update's metrics."""
    history: list[dict[str, float]]
    """Every update's metrics from this call."""
    done: bool


def scoreless_warning(scoreless: Sequence[int], *, names: Sequence[str], window: int, step: int,
                      total: int) -> str | None:
    """The halfway warning's text, or None when every partner has scored lately."""
    if not scoreless:
        return None
    listed = ", ".join(names[i] for i in scoreless)
    return (f"warning: the ego is at {step:,} of {total:,} steps and its last {window} games with "
            f"{len(scoreless)} of {len(names)} pool partners all returned 0 ({listed}); MEP's stalled "
            f"shipped egos looked like this, and two of three never recovered (docs/results/mep_ego_collapse.md)")


def shaping_clock_after(clock: int, *, steps: int, horizon: int, hold: float | None, scoreless: bool,
                        before_halfway: bool) -> int:
    """Where the shaping anneal's clock stands after an update of ``steps`` (the weight is
    ``linear_schedule(clock, 1 -> 0 over horizon)``).

    With a ``hold``, the anneal pauses at that weight while any pool partner is scoreless, until the
    ego's halfway point: an ego whose shaping ended before it scored with its hardest partners
    stalled on 2 of 3 coordination_ring populations (docs/results/mep_ego_collapse.md). Without
    one, the clock is the step count.
    """
    paused = (hold is not None and scoreless and before_halfway
              and linear_schedule(clock + steps, start=1.0, end=0.0, horizon=horizon) < hold)
    return clock if paused else clock + steps


def train_against_pool(config: BaselineConfig, *, out: Path, partners: Sequence[PolicyNet], alpha: float,
                       total_steps: int | None = None, return_window: int = 20, saved: dict[str, Any] | None = None,
                       progress: bool = True, max_updates: int | None = None,
                       earlier_wall_s: float = 0.0, partner_names: Sequence[str] | None = None,
                       seed: int | None = None, shaping_horizon: int | None = None,
                       shaping_hold: float | None = None) -> EgoResult:
    """Train (or continue, from ``saved``) the ego for ``total_steps`` (default ``config.total_steps``)
    against ``partners``; a finished ego given more steps trains on from its saved state.

    ``partner_names`` (default: "partner i") name the partners in the halfway warning. ``seed`` and
    ``shaping_horizon`` (default: the config's) let MEP vary its ego without changing its stage 1;
    ``shaping_hold`` pauses the shaping anneal while a partner is scoreless (``shaping_clock_after``).

    ``earlier_wall_s`` (the training time of the stage that produced the pool) is added to the final
    checkpoint's ``wall_hours``, so that it reports the method's whole cost.
    """
    if not partners:
        raise ValueError("the partner pool is empty")
    if saved is not None and saved.get("stage") != STAGE:
        raise ValueError(f"{out / RESUME_FILE} holds stage {saved.get('stage')!r}, not {STAGE!r}")
    torch.set_num_threads(config.threads)

    layout = run_layout(config)
    engine = Engine(layout, rules=config.rules, horizon=config.horizon)  # type: ignore[arg-type]
    encoder = LosslessEncoder(engine)
    n, t_len = config.num_envs, config.num_steps
    num_updates = max(1, math.ceil((total_steps or config.total_steps) / config.batch_size))
    halfway = math.ceil(num_updates / 2)
    names = list(partner_names) if partner_names is not None else [f"partner {i}" for i in range(len(partners))]
    if len(names) != len(partners):
        raise ValueError(f"{len(names)} partner names for {len(partners)} partners")
    env_ids = np.arange(n)
    seats = env_ids % 2  # the ego's player index in each environment: both seats are trained

    # The ego's generator is offset from the population's so that it does not replay its draws.
    seed = config.seed if seed is None else seed
    shaping_horizon = config.shaping_horizon if shaping_horizon is None else shaping_horizon
    generator = seed_everything(seed + 1_000_003)
    net = PolicyNet(plain_network_config(config, layout))
    optimizer = torch.optim.Adam(net.parameters(), lr=config.lr, eps=config.adam_eps)
    hypers = initial_hypers(config)
    pool = [p.eval() for p in partners]
    set_precision([net, *pool], config.precision)
    for p in pool:
        p.requires_grad_(False)
    tracker = PartnerReturns(len(pool), return_window)

    def draw_partners(count: int) -> np.ndarray:
        probs = torch.from_numpy(tracker.probs(alpha))
        return torch.multinomial(probs, count, replacement=True, generator=generator).numpy()

    state = engine.reset(n)
    partner = draw_partners(n)
    ep_sparse = np.zeros(n)
    ep_shaped = np.zeros(n)
    update, wall_before = 0, 0.0
    shaping_clock = 0
    if saved is not None:
        net.load_state_dict(saved["net"])
        optimizer.load_state_dict(saved["optimizer"])
        generator.set_state(saved["generator"])
        tracker.load_state_dict(saved["tracker"])
        state = State(*(a.numpy().copy() for a in saved["engine_state"]))
        partner = saved["partner"].numpy().copy()
        ep_sparse, ep_shaped = saved["ep_sparse"].numpy().copy(), saved["ep_shaped"].numpy().copy()
        update, wall_before = int(saved["update"]), float(saved["wall"])
        shaping_clock = int(saved.get("shaping_clock", update * config.batch_size))  # older saves: the steps

    buf = RolloutBuffer.allocate(num_steps=t_len, num_envs=n, obs_shape=encoder.shape)
    obs_np = np.empty((n, 2, *encoder.shape), dtype=np.float32)
    start = time.perf_counter()
    last_save = start
    history: list[dict[str, float]] = []
    bar = (progress_bar(total=num_updates * config.batch_size, initial=update * config.batch_size,
                        desc=f"{config.algorithm} ego {config.layout} s{seed}") if progress else None)

    def save() -> None:
        save_resume(out, {
            "stage": STAGE, "net": net.state_dict(), "optimizer": optimizer.state_dict(),
            "generator": generator.get_state(), "tracker": tracker.state_dict(),
            "engine_state": [torch.from_numpy(a.copy()) for a in state.arrays()],
            "partner": torch.from_numpy(partner.copy()), "ep_sparse": torch.from_numpy(ep_sparse),
            "ep_shaped": torch.from_numpy(ep_shaped), "update": update, "done": update >= num_updates,
            "wall": wall_before + time.perf_counter() - start, "shaping_clock": shaping_clock,
        })

    metrics: dict[str, float] = {}
    updates_this_call = 0
    stop = StopRequest()  # SIGTERM / Ctrl-C: finish the current update, save, and return (resumable)
    while (update < num_updates and (max_updates is None or updates_this_call < max_updates)
           and not stop.requested):
        t_update = time.perf_counter()
        timing = dict.fromkeys(TIMING_PARTS, 0.0)
        shaping = linear_schedule(shaping_clock, start=1.0, end=0.0, horizon=shaping_horizon)
        finished_sparse: list[float] = []
        finished_shaped: list[float] = []

        # --- rollout --------------------------------------------------------------------------
        with torch.no_grad():
            for t in range(t_len):
                t0 = time.perf_counter()
                encoder.encode(state, out=obs_np)
                ego_obs = torch.from_numpy(obs_np[env_ids, seats])
                partner_obs = torch.from_numpy(obs_np[env_ids, 1 - seats])
                t1 = time.perf_counter()
                timing["encode"] += t1 - t0
                logits, value = net(ego_obs)
                partner_probs = torch.empty((n, 6))
                for i in np.unique(partner):
                    plays = np.flatnonzero(partner == i)
                    partner_probs[plays] = torch.softmax(pool[i](partner_obs[plays])[0], dim=1)
                logp_all = torch.log_softmax(logits, dim=1)
                action = categorical_sample(logp_all.exp(), generator=generator)
                partner_action = categorical_sample(partner_probs, generator=generator)
                t2 = time.perf_counter()
                timing["forward"] += t2 - t1

                result, sparse, shaped = step_with_partner(engine, state, ego_action=action,
                                                           partner_action=partner_action, env_ids=env_ids, seats=seats)
                state = result.state
                timing["engine"] += time.perf_counter() - t2

                buf.obs[t] = ego_obs
                buf.actions[t] = action
                buf.logprobs[t] = logp_all.gather(1, action.unsqueeze(1)).squeeze(1)
                buf.values[t] = value
                buf.rewards[t] = torch.from_numpy((sparse + shaping * shaped).astype(np.float32))
                buf.dones[t] = torch.from_numpy(result.done.astype(np.float32))
                ep_sparse += sparse
                ep_shaped += shaped
                done_envs = np.flatnonzero(result.done)
                for i in done_envs:
                    tracker.add(int(partner[i]), float(ep_sparse[i]))
                    finished_sparse.append(float(ep_sparse[i]))
                    finished_shaped.append(float(ep_shaped[i]))
                    ep_sparse[i] = 0.0
                    ep_shaped[i] = 0.0
                if len(done_envs):  # a new episode, a new partner
                    partner[done_envs] = draw_partners(len(done_envs))

            encoder.encode(state, out=obs_np)
            _, next_value = net(torch.from_numpy(obs_np[env_ids, seats]))
            advantages, returns = compute_gae(rewards=buf.rewards, values=buf.values, dones=buf.dones,
                                              next_value=next_value, gamma=config.gamma, lam=hypers["gae_lambda"])

        # --- PPO update -----------------------------------------------------------------------
        stats = ppo_update(net, optimizer, obs=buf.obs.flatten(0, 1), actions=buf.actions.flatten(),
                           logprobs=buf.logprobs.flatten(), values=buf.values.flatten(),
                           advantages=advantages.flatten(), returns=returns.flatten(), hypers=hypers, config=config,
                           generator=generator, timing=timing)
        update += 1
        updates_this_call += 1

        # --- log ------------------------------------------------------------------------------
        now = time.perf_counter()
        elapsed = now - t_update
        means = tracker.means()
        probs = tracker.probs(alpha)
        scoreless = tracker.scoreless()
        shaping_clock = shaping_clock_after(shaping_clock, steps=config.batch_size, horizon=shaping_horizon,
                                            hold=shaping_hold, scoreless=bool(scoreless),
                                            before_halfway=update < halfway)
        metrics = {
            "step": float(update * config.batch_size), "update": float(update), "wall_s": wall_before + now - start,
            "charts/steps_per_s": config.batch_size / elapsed,
            "charts/sparse_return": float(np.mean(finished_sparse)) if finished_sparse else math.nan,
            "charts/shaped_return": float(np.mean(finished_shaped)) if finished_shaped else math.nan,
            "charts/episodes": float(len(finished_sparse)),
            "charts/shaping_weight": shaping,
            "pool/partners_played": float((tracker.count > 0).sum()),
            "pool/worst_partner_return": float(means.min()) if np.isfinite(means).all() else math.nan,
            "pool/best_partner_return": float(means.max()) if np.isfinite(means).any() else math.nan,
            "pool/max_partner_prob": float(probs.max()),
            "pool/scoreless_partners": float(len(scoreless)),
            **{name: stats[key] for key, name in LOSS_NAMES.items()},
            **{f"time/{key}": val for key, val in timing.items()}, "time/update": elapsed,
        }
        history.append(metrics)
        append_csv(out / "metrics.csv", metrics)
        if bar is not None:
            bar.update(config.batch_size)
            bar.set_postfix_str(f"{metrics['charts/steps_per_s']:.0f} st/s ret {metrics['charts/sparse_return']:.1f}")
        if update == halfway:
            warning = scoreless_warning(scoreless, names=names, window=return_window,
                                        step=update * config.batch_size, total=num_updates * config.batch_size)
            if warning is not None:
                (bar.write if bar is not None else print)(warning, file=sys.stderr)
        if now - last_save >= 60.0 * config.checkpoint_minutes:
            save()
            write_plain_checkpoint(out / CHECKPOINT_FILE, config=config, net=net, steps=update * config.batch_size,
                                   metrics=metrics)
            last_save = now

    stop.restore()
    if bar is not None:
        bar.close()
    done = update >= num_updates
    if done and updates_this_call == 0 and (out / FINAL_FILE).is_file():  # resumed a finished run
        return EgoResult(checkpoint=out / FINAL_FILE, metrics=metrics, history=history, done=True)
    save()
    steps = update * config.batch_size
    checkpoint = write_plain_checkpoint(out / CHECKPOINT_FILE, config=config, net=net, steps=steps, metrics=metrics)
    if done:
        wall = metrics.get("wall_s", wall_before) + earlier_wall_s
        checkpoint = write_plain_checkpoint(out / FINAL_FILE, config=config, net=net, steps=steps,
                                            metrics={**metrics, "wall_s_total": wall, "wall_hours": wall / 3600.0})
    return EgoResult(checkpoint=checkpoint, metrics=metrics, history=history, done=done)
