"""The paper's 100 x 100 cooperative matrix game: self-play, MEP and E3T, their cross-play, Figures 3(a) and 7(b).

The game is one-shot and common-payoff: player 1 picks row a, player 2 column b, both get
``M[a, b]``. ``M`` has 1 on the diagonal, 0.2 beside it from the third action on, and one more 1 at
(row 2, column 1) (1-indexed, as in REFERENCE.md); everything else is 0. So the top-left 2 x 2 block
pays 1 in three of its cells: a player-1 policy on action 2 earns 1 whether its partner plays action
1 or 2, which makes that corner the one convention that survives partners it never met.

Every policy is a softmax over 100 logits, one per seed, used in either seat. All expectations are
exact (no sampling): each trainer computes the expected payoff of each of its own actions, the
vector ``values``, and takes a natural-policy-gradient step, ``logits += lr * (values - pi . values)``
(for a tabular softmax policy this is the Fisher-preconditioned exact gradient of the expected
return; the plain gradient is ``pi * (values - pi . values)``). Runs are therefore deterministic; the
seeds differ only in their initial logits, drawn from N(0, init_scale^2). Symmetry breaking that
sampled RL gets from its sampling noise comes here from that initial noise.

- Self-play: one policy in both seats, trained on the joint payoff ``pi^T M pi`` (gradient through
  both players): ``values = M pi + M^T pi``.
- E3T: the ego plays seat 1 against the partner ``eps * uniform + (1 - eps) * pi_ego`` in seat 2,
  the partner treated as a fixed copy (no gradient through it): ``values = M partner``.
- MEP: stage 1 trains ``mep_population`` self-play policies per seed with the population-entropy
  bonus ``coef * -log(mean_k pi_k(a))`` added to the payoff of action a; stage 2 trains an ego in
  seat 1 against the members and their earlier checkpoints in seat 2, each partner weighted by
  ``rank(1 / return)^alpha`` of the ego's current return with it.

Cross-play of a method is the seeds x seeds matrix ``X[i, j] = pi_i^T M pi_j`` (seed i in seat 1,
seed j in seat 2); its mean return is over the pairs i != j. "Steps to 1" is the first gradient step
after which that mean is within ``tol`` of 1.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from agents.population import population_entropy_bonus, prioritized_probs

NUM_ACTIONS = 100
"""Actions per player."""
NEIGHBOUR_PAYOFF = 0.2
"""Payoff of the cells beside the diagonal, from the third action on."""
DEFAULT_EPS_SWEEP = tuple(round(0.1 * k, 1) for k in range(11))
"""The eps values of Figure 7(b)."""


@dataclass(frozen=True)
class MatrixConfig:
    """Settings of the matrix-game experiment (all methods share the step size and initial logits)."""

    seeds: int = 10
    """Independent seeds per method (and per eps in the sweep)."""
    steps: int = 1000
    """Gradient steps per trained policy: self-play, E3T, and each MEP stage."""
    lr: float = 3.0
    """Natural-policy-gradient step size on the logits."""
    init_scale: float = 0.05
    """Standard deviation of the initial logits (a near-uniform policy, like a PPO head at init). The outcome
    depends on it: larger noise needs a larger eps before E3T's seeds agree (0.1: eps >= 0.6; 0.2: eps >= 0.9)."""
    eps: float = 0.5
    """E3T's partner mixture weight on the uniform policy."""
    mep_population: int = 5
    """MEP stage 1: members per seed."""
    mep_coef: float = 0.5
    """MEP stage 1: weight lambda of the population-entropy bonus."""
    mep_alphas: tuple[float, ...] = (3.0, 0.0)
    """MEP stage 2: exponents of the rank-based prioritised sampling, one MEP ego per value (3 is MEP's;
    0 samples the pool uniformly). With exact returns, alpha > 0 makes stage 2 a max-min game: the
    weighted partner mixture turns to the members that put the least mass where the ego plays, so
    the ego stays mixed (most likely action near 0.15 after 1,000 steps, cross-play about 0.03, at
    alpha 1 and 3 alike) instead of settling on the top-left block; averaging each partner's return
    over the last 20 or 100 steps before ranking did not change that (0.034, 0.067 over 5 seeds)."""
    mep_checkpoints: int = 4
    """MEP stage 2: earlier checkpoints of each member added to the pool (evenly spaced in stage 1)."""
    tol: float = 1e-3
    """A mean cross-play return within tol of 1 counts as reaching 1."""
    base_seed: int = 0
    """Seed k uses generator seed base_seed + k."""
    sweep: tuple[float, ...] = field(default=DEFAULT_EPS_SWEEP)
    """E3T eps values of the sweep (Figure 7(b))."""


@dataclass
class MethodResult:
    """One method trained on every seed."""

    name: str
    probs: torch.Tensor
    """(seeds, actions) final policies."""
    history: list[float]
    """Mean cross-play return (i != j) after each gradient step of the ego's training."""
    steps_to_1: int | None
    """First step of ``history`` within tol of 1, or None."""
    extra_steps: int = 0
    """Gradient steps spent before the ego's training (MEP stage 1: population x steps)."""

    @property
    def crossplay(self) -> torch.Tensor:
        return crossplay_matrix(self.probs, payoff_matrix())

    @property
    def total_steps_to_1(self) -> int | None:
        return None if self.steps_to_1 is None else self.extra_steps + self.steps_to_1


# ----------------------------------------------------------------------------------------------
# The game


def payoff_matrix(n: int = NUM_ACTIONS) -> torch.Tensor:
    """``M`` (0-indexed here): M[i, i] = 1; M[i+1, i] = M[i, i+1] = 0.2 for i >= 2; M[1, 0] = 1."""
    m = torch.eye(n, dtype=torch.float64)
    for i in range(2, n - 1):  # 1-indexed i >= 3
        m[i + 1, i] = m[i, i + 1] = NEIGHBOUR_PAYOFF
    m[1, 0] = 1.0  # 1-indexed M[2, 1]; M[1, 1] is already on the diagonal
    return m


def crossplay_matrix(probs: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
    """``X[i, j] = pi_i^T M pi_j``: expected payoff of policy i in seat 1 with policy j in seat 2."""
    return probs @ m @ probs.T


def mean_crossplay(x: torch.Tensor) -> float:
    """Mean of a square cross-play matrix over the pairs of different seeds (the diagonal when only one)."""
    n = x.shape[0]
    if n == 1:
        return float(x[0, 0])
    return float((x.sum() - x.diagonal().sum()) / (n * (n - 1)))


def init_logits(seeds: Sequence[int], shape: tuple[int, ...], *, scale: float) -> torch.Tensor:
    """Initial logits ``(len(seeds), *shape)``, each seed's from its own generator."""
    out = []
    for seed in seeds:
        gen = torch.Generator().manual_seed(seed)
        out.append(scale * torch.randn(shape, generator=gen, dtype=torch.float64))
    return torch.stack(out)


def npg_step(logits: torch.Tensor, values: torch.Tensor, *, lr: float) -> torch.Tensor:
    """One exact natural-policy-gradient step of softmax policies: ``logits + lr * advantage``."""
    probs = logits.softmax(dim=-1)
    advantage = values - (probs * values).sum(dim=-1, keepdim=True)
    return logits + lr * advantage


def _steps_to_1(history: Sequence[float], tol: float) -> int | None:
    return next((t + 1 for t, x in enumerate(history) if x >= 1.0 - tol), None)


# ----------------------------------------------------------------------------------------------
# Trainers. Policies are batched over seeds: logits (seeds, actions); M @ p is written p @ M.T.


def train_self_play(logits: torch.Tensor, m: torch.Tensor, *, steps: int, lr: float,
                    tol: float) -> MethodResult:
    """One policy per seed in both seats, trained on the joint payoff (values = M pi + M^T pi)."""
    history = []
    for _ in range(steps):
        probs = logits.softmax(dim=-1)
        logits = npg_step(logits, probs @ m.T + probs @ m, lr=lr)
        history.append(mean_crossplay(crossplay_matrix(logits.softmax(dim=-1), m)))
    return MethodResult("SP", logits.softmax(dim=-1), history, _steps_to_1(history, tol))


def e3t_partner(probs: torch.Tensor, *, eps: float) -> torch.Tensor:
    """E3T's mixture partner: ``eps * uniform + (1 - eps) * pi_ego``."""
    return eps / probs.shape[-1] + (1.0 - eps) * probs


def train_e3t(logits: torch.Tensor, m: torch.Tensor, *, eps: float, steps: int, lr: float,
              tol: float) -> MethodResult:
    """The ego in seat 1 against its own eps-mixture in seat 2 (a fixed copy each step: values = M partner)."""
    history = []
    for _ in range(steps):
        partner = e3t_partner(logits.softmax(dim=-1), eps=eps)
        logits = npg_step(logits, partner @ m.T, lr=lr)
        history.append(mean_crossplay(crossplay_matrix(logits.softmax(dim=-1), m)))
    return MethodResult("E3T", logits.softmax(dim=-1), history, _steps_to_1(history, tol))


def train_mep_population(logits: torch.Tensor, m: torch.Tensor, *, coef: float, steps: int, lr: float,
                         checkpoints: int) -> torch.Tensor:
    """MEP stage 1 on logits (seeds, members, actions): self-play plus the population-entropy bonus.

    Returns the partner pool (seeds, members * (checkpoints + 1), actions): the final members and
    ``checkpoints`` evenly spaced earlier versions of each (the first at step 0).
    """
    every = max(1, steps // max(1, checkpoints))
    pool: list[torch.Tensor] = []
    for t in range(steps):
        if checkpoints and t % every == 0 and len(pool) < checkpoints:
            pool.append(logits.softmax(dim=-1))
        probs = logits.softmax(dim=-1)
        # The bonus of every action a for member k: coef * -log(mean over members of pi(a)).
        bonus = population_entropy_bonus(probs.transpose(0, 1), coef=coef).unsqueeze(1)
        logits = npg_step(logits, probs @ m.T + probs @ m + bonus, lr=lr)
    pool.append(logits.softmax(dim=-1))
    return torch.cat(pool, dim=1)


def train_mep_ego(logits: torch.Tensor, pool: torch.Tensor, m: torch.Tensor, *, alpha: float, steps: int,
                  lr: float, tol: float) -> MethodResult:
    """MEP stage 2: the ego in seat 1 against the pool in seat 2, partners weighted by rank(1/return)^alpha."""
    history = []
    for _ in range(steps):
        probs = logits.softmax(dim=-1)
        returns = torch.einsum("sa,ab,spb->sp", probs, m, pool)
        weights = torch.from_numpy(prioritized_probs(returns.numpy(), alpha=alpha))
        partner = torch.einsum("sp,spb->sb", weights, pool)
        logits = npg_step(logits, partner @ m.T, lr=lr)
        history.append(mean_crossplay(crossplay_matrix(logits.softmax(dim=-1), m)))
    return MethodResult("MEP", logits.softmax(dim=-1), history, _steps_to_1(history, tol))


def train_mep(config: MatrixConfig, m: torch.Tensor, ego: torch.Tensor) -> list[MethodResult]:
    """MEP stage 1 once per seed (members drawn from seeds disjoint from the egos'), then one stage-2 ego
    from ``ego`` per alpha of ``config.mep_alphas``."""
    seeds = range(config.base_seed, config.base_seed + config.seeds)
    members = init_logits([10_000 + s for s in seeds], (config.mep_population, m.shape[0]), scale=config.init_scale)
    pool = train_mep_population(members, m, coef=config.mep_coef, steps=config.steps, lr=config.lr,
                                checkpoints=config.mep_checkpoints)
    results = []
    for alpha in config.mep_alphas:
        result = train_mep_ego(ego, pool, m, alpha=alpha, steps=config.steps, lr=config.lr, tol=config.tol)
        result.name = f"MEP a={alpha:g}"
        result.extra_steps = config.mep_population * config.steps
        results.append(result)
    return results


# ----------------------------------------------------------------------------------------------
# The experiment


@dataclass
class MatrixResults:
    methods: list[MethodResult]
    sweep: dict[float, MethodResult]
    """E3T trained with each eps of the sweep."""


def run_experiment(config: MatrixConfig) -> MatrixResults:
    """Train SP, MEP and E3T on ``config.seeds`` seeds, and E3T once per eps of the sweep."""
    torch.set_num_threads(1)
    m = payoff_matrix()
    seeds = list(range(config.base_seed, config.base_seed + config.seeds))
    logits = init_logits(seeds, (m.shape[0],), scale=config.init_scale)
    steps, lr, tol = config.steps, config.lr, config.tol
    methods = [
        train_self_play(logits, m, steps=steps, lr=lr, tol=tol),
        *train_mep(config, m, logits),
        train_e3t(logits, m, eps=config.eps, steps=steps, lr=lr, tol=tol),
    ]
    sweep = {eps: train_e3t(logits, m, eps=eps, steps=steps, lr=lr, tol=tol) for eps in config.sweep}
    return MatrixResults(methods=methods, sweep=sweep)


def in_top_left(probs: torch.Tensor) -> torch.Tensor:
    """Per seed: whether its most likely action is one of the first two (the block that pays 1)."""
    return probs.argmax(dim=-1) < 2


def summary_rows(results: MatrixResults) -> list[dict[str, object]]:
    rows: list[dict[str, object]] = []
    for r in results.methods:
        x = r.crossplay
        rows.append({
            "method": r.name,
            "crossplay_mean": mean_crossplay(x),
            "crossplay_min": float(x.min()),
            "selfplay_mean": float(x.diagonal().mean()),
            "seeds_top_left": int(in_top_left(r.probs).sum()),
            "seeds": int(r.probs.shape[0]),
            "steps_to_1": r.steps_to_1,
            "total_steps_to_1": r.total_steps_to_1,
            "argmax_actions_1_indexed": [int(a) + 1 for a in r.probs.argmax(dim=-1)],
        })
    return rows


def _steps_text(value: object) -> str:
    """A step count for the table, "never" for None."""
    return "never" if value is None else str(value)


def format_table(results: MatrixResults) -> str:
    head = (f"{'method':<9} {'cross-play':>10} {'min':>6} {'self-play':>9} {'top-left':>8} "
            f"{'steps to 1':>10} {'all steps to 1':>14}")
    lines = [head, "-" * len(head)]
    for row in summary_rows(results):
        lines.append(f"{row['method']:<9} {row['crossplay_mean']:>10.4f} {row['crossplay_min']:>6.3f} "
                     f"{row['selfplay_mean']:>9.4f} {row['seeds_top_left']:>4}/{row['seeds']:<3} "
                     f"{_steps_text(row['steps_to_1']):>10} {_steps_text(row['total_steps_to_1']):>14}")
    lines.append("")
    lines.append("E3T eps sweep: eps, mean cross-play, steps to 1")
    for eps, r in results.sweep.items():
        lines.append(f"  {eps:4g}  {mean_crossplay(r.crossplay):.4f}  {_steps_text(r.steps_to_1)}")
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# Figures


def _pyplot():  # type: ignore[no-untyped-def]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_crossplay(results: MatrixResults, path: Path) -> Path:
    """Figure 3(a): the payoff matrix's corner, then one seeds x seeds cross-play heatmap per method."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 1 + len(results.methods), figsize=(4.0 * (1 + len(results.methods)), 4.0),
                             layout="constrained")
    corner = payoff_matrix()[:12, :12].numpy()
    axes[0].imshow(corner, cmap="viridis", vmin=0, vmax=1)
    axes[0].set_title("payoff matrix, actions 1-12")
    ticks = np.arange(0, 12, 2)
    axes[0].set_xticks(ticks, [str(t + 1) for t in ticks])
    axes[0].set_yticks(ticks, [str(t + 1) for t in ticks])
    axes[0].set_xlabel("player 2 action")
    axes[0].set_ylabel("player 1 action")
    image = None
    for ax, r in zip(axes[1:], results.methods, strict=True):
        x = r.crossplay.numpy()
        image = ax.imshow(x, cmap="viridis", vmin=0, vmax=1)
        ax.set_title(f"{r.name}: cross-play {mean_crossplay(r.crossplay):.2f}")
        n = x.shape[0]
        ax.set_xticks(range(n), [str(k + 1) for k in range(n)])
        ax.set_yticks(range(n), [str(k + 1) for k in range(n)])
        ax.set_xlabel("seed (player 2)")
    axes[1].set_ylabel("seed (player 1)")
    if image is not None:
        fig.colorbar(image, ax=list(axes), shrink=0.8, label="expected return")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path


def plot_eps_sweep(results: MatrixResults, path: Path) -> Path:
    """Figure 7(b): E3T's mean cross-play return against eps, and the gradient steps it took to reach 1."""
    plt = _pyplot()
    fig, (ax, ax_steps) = plt.subplots(1, 2, figsize=(10.0, 3.6), layout="constrained")
    eps = list(results.sweep)
    ax.plot(eps, [mean_crossplay(results.sweep[e].crossplay) for e in eps], marker="o")
    ax.set_xlabel("eps (partner's weight on the uniform policy)")
    ax.set_ylabel("mean cross-play return")
    ax.set_ylim(-0.02, 1.05)
    ax.set_title(f"E3T cross-play, {results.methods[0].probs.shape[0]} seeds")
    ax.grid(alpha=0.3)
    reached = [(e, results.sweep[e].steps_to_1) for e in eps if results.sweep[e].steps_to_1 is not None]
    ax_steps.plot([e for e, _ in reached], [s for _, s in reached], marker="o", color="tab:orange")
    ax_steps.set_xlim(ax.get_xlim())
    ax_steps.set_xlabel("eps")
    ax_steps.set_ylabel("gradient steps to cross-play 1")
    ax_steps.set_title("steps to reach 1 (eps that never reach it omitted)")
    ax_steps.grid(alpha=0.3)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path


# ----------------------------------------------------------------------------------------------
# Command line: python -m agents matrix


def add_matrix_arguments(parser: argparse.ArgumentParser) -> None:
    defaults = MatrixConfig()
    parser.add_argument("--seeds", type=int, default=defaults.seeds, help="seeds per method (default: %(default)s)")
    parser.add_argument("--steps", type=int, default=defaults.steps,
                        help="gradient steps per trained policy and MEP stage (default: %(default)s)")
    parser.add_argument("--eps", type=float, default=defaults.eps, help="E3T's eps (default: %(default)s)")
    parser.add_argument("--lr", type=float, default=defaults.lr, help="NPG step size (default: %(default)s)")
    parser.add_argument("--init-scale", type=float, default=defaults.init_scale,
                        help="std of the initial logits (default: %(default)s)")
    parser.add_argument("--mep-population", type=int, default=defaults.mep_population,
                        help="MEP members per seed (default: %(default)s)")
    parser.add_argument("--mep-coef", type=float, default=defaults.mep_coef,
                        help="MEP population-entropy weight lambda (default: %(default)s)")
    parser.add_argument("--mep-alpha", type=str, default=",".join(f"{a:g}" for a in defaults.mep_alphas),
                        help="comma-separated MEP prioritised-sampling exponents, one MEP row each "
                             "(default: %(default)s)")
    parser.add_argument("--sweep", type=str, default=",".join(f"{e:g}" for e in defaults.sweep),
                        help="comma-separated eps values of the sweep (default: %(default)s)")
    parser.add_argument("--out", type=Path, default=Path("runs/matrix"),
                        help="folder for the PNGs and results.json (default: %(default)s)")


def _floats(text: str) -> tuple[float, ...]:
    return tuple(float(part) for part in text.split(",") if part.strip())


def run_matrix(args: argparse.Namespace) -> int:
    config = MatrixConfig(seeds=args.seeds, steps=args.steps, eps=args.eps, lr=args.lr, init_scale=args.init_scale,
                          mep_population=args.mep_population, mep_coef=args.mep_coef,
                          mep_alphas=_floats(args.mep_alpha), sweep=_floats(args.sweep))
    results = run_experiment(config)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    plot_crossplay(results, out / "figure3a_matrix_crossplay.png")
    plot_eps_sweep(results, out / "figure7b_eps_sweep.png")
    record = {
        "config": asdict(config),
        "methods": summary_rows(results),
        "crossplay": {r.name: r.crossplay.tolist() for r in results.methods},
        "eps_sweep": {f"{e:g}": {"crossplay_mean": mean_crossplay(r.crossplay), "steps_to_1": r.steps_to_1}
                      for e, r in results.sweep.items()},
    }
    (out / "results.json").write_text(json.dumps(record, indent=2) + "\n")
    print(format_table(results))
    print(f"\nsteps: {config.steps} per policy and MEP stage; MEP's all-steps count adds its stage 1 "
          f"({config.mep_population} members x {config.steps})")
    print(f"wrote {out / 'figure3a_matrix_crossplay.png'}, {out / 'figure7b_eps_sweep.png'}, {out / 'results.json'}")
    return 0
