"""PPO self-play really learns: from no soups at all to at least one delivered soup per episode."""

import os

from agents.e3t import TrainConfig, algorithm_defaults, train
from agents.evaluate import available_cpus

SOUP = 20.0


def test_self_play_learns_to_deliver_a_soup_per_episode_on_cramped_room(tmp_path):
    # The reference hyperparameters on the smallest paper layout (5x4). Typically one soup per
    # episode (sparse return 20) is reached after about 300k steps; the test stops as soon as an
    # update's episodes average a soup, and gives up at 900k steps. It is the suite's slowest test,
    # so it takes two threads where there are two, and bfloat16 where the CPU has it natively. Beside a
    # training run on a 2-core machine two threads oversubscribe the cores (the suite took 40:50 beside
    # one on 2026-12-24, 4:01 alone): E3T_TEST_THREADS=1 gives the test one.
    threads = int(os.environ.get("E3T_TEST_THREADS", min(2, available_cpus())))
    config = TrainConfig(**algorithm_defaults("sp"), layout="cramped_room", seed=0, threads=threads, precision="auto",
                         total_steps=900_000, checkpoint_minutes=1e9)
    out = tmp_path / "run"
    first = train(config, out=out, progress=False, max_updates=1)
    returns = [first.metrics["charts/sparse_return"]]
    assert returns[0] < SOUP  # a fresh policy delivers (almost) nothing
    while returns[-1] < SOUP and len(returns) < config.num_updates:
        result = train(config, out=out, resume=True, progress=False, max_updates=1)
        returns.append(result.metrics["charts/sparse_return"])
    assert returns[-1] >= SOUP, f"sparse returns per update: {[round(r, 1) for r in returns]}"
