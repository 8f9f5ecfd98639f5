"""The inference batcher: one act_many per policy per window, results to the right games, errors to all."""

from __future__ import annotations

import asyncio
from concurrent.futures import ThreadPoolExecutor

import pytest

from agents.overcooked import Engine, load_layout
from agents.policy import Policy, PolicyInfo, PolicySession
from server.batcher import InferenceBatcher, can_batch


class _Session(PolicySession):
    def __init__(self, action: int) -> None:
        self.action = action

    def act(self, state, partner_last_action):  # type: ignore[no-untyped-def]
        return self.action


class BatchingPolicy(Policy):
    def __init__(self, *, fail: bool = False) -> None:
        self.info = PolicyInfo(name="batching", algorithm="fake", layout=None)
        self.calls: list[list[int | None]] = []
        self.fail = fail

    def session(self, *, layout, seat, seed=0):  # type: ignore[no-untyped-def]
        return _Session(seed)

    def act_many(self, sessions, states, partner_last_actions):  # type: ignore[no-untyped-def]
        self.calls.append(list(partner_last_actions))
        if self.fail:
            raise RuntimeError("the network produced NaNs")
        return [s.action for s in sessions]


STATE = Engine(load_layout("cramped_room")).reset(1)


def _submit_all(batcher: InferenceBatcher, policy: BatchingPolicy, n: int, *, cancel: int | None = None) -> list:
    async def scenario() -> list:
        futures = [batcher.submit(policy, policy.session(layout=None, seat=0, seed=i), STATE, i) for i in range(n)]
        if cancel is not None:
            futures[cancel].cancel()
        return await asyncio.gather(*futures, return_exceptions=True)

    return asyncio.run(scenario())


def test_requests_within_the_window_share_one_call_and_get_their_own_action():
    policy = BatchingPolicy()
    sizes: list[int] = []
    with ThreadPoolExecutor(1) as pool:
        batcher = InferenceBatcher(pool, window_s=0.01, on_batch=lambda games, ms: sizes.append(games))
        results = _submit_all(batcher, policy, 5)
    assert results == [0, 1, 2, 3, 4]
    assert policy.calls == [[0, 1, 2, 3, 4]] and sizes == [5]


def test_a_full_batch_goes_at_once_and_the_rest_waits_for_the_window():
    policy = BatchingPolicy()
    with ThreadPoolExecutor(1) as pool:
        results = _submit_all(InferenceBatcher(pool, window_s=0.01, max_batch=3), policy, 5)
    assert results == [0, 1, 2, 3, 4] and policy.calls == [[0, 1, 2], [3, 4]]


def test_a_cancelled_request_is_skipped_and_an_error_reaches_every_game():
    with ThreadPoolExecutor(1) as pool:
        results = _submit_all(InferenceBatcher(pool, window_s=0.005), BatchingPolicy(), 3, cancel=1)
        assert results[0] == 0 and isinstance(results[1], asyncio.CancelledError) and results[2] == 2
        failed = _submit_all(InferenceBatcher(pool, window_s=0.005), BatchingPolicy(fail=True), 2)
    assert all(isinstance(r, RuntimeError) and "NaNs" in str(r) for r in failed)


def test_only_policies_with_act_many_are_batched():
    from agents.policy import ScriptedPolicy

    assert can_batch(BatchingPolicy()) and not can_batch(ScriptedPolicy("random"))


@pytest.mark.parametrize("games", [4])
def test_games_of_one_e3t_agent_share_forward_passes_and_all_complete(sqlite_url, games):
    import torch

    from agents.e3t_policy import E3TPolicy
    from agents.networks import NetworkConfig, PartnerPredictor, PolicyNet
    from server.outbox import Outbox
    from server.protocol import ReadyMessage, RoundEndMessage
    from tests.server.test_game import Harness, _create, _drain

    layout = load_layout("cramped_room")
    config = NetworkConfig(in_channels=26, height=layout.height, width=layout.width)
    torch.manual_seed(0)
    policy = E3TPolicy(policy_net=PolicyNet(config), predictor=PartnerPredictor(config), layout=layout,
                       info=PolicyInfo(name="e3t_tiny", algorithm="e3t", layout="cramped_room"))
    harness = Harness(sqlite_url, tick_ms=20.0, inference_batch_ms=5.0)
    harness.registry.add(policy)

    async def scenario() -> list:
        async with harness as manager:
            started = [await _create(manager, agent="e3t_tiny", human_seat=0) for _ in range(games)]
            outboxes = [Outbox(capacity=1000) for _ in started]
            for game, outbox in zip(started, outboxes, strict=True):
                game.attach(outbox)
                game.handle(ReadyMessage(), received_at=0.0)
            return [await _drain(outbox) for outbox in outboxes]

    ends = [messages[-1] for messages in asyncio.run(scenario())]
    assert all(isinstance(m, RoundEndMessage) and m.reason == "completed" for m in ends)
    assert max(harness.metrics.inference_batch) >= 2  # games that ask within the window share a pass
