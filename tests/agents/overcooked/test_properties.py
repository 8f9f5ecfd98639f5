"""Invariants of the engine under random states and random play (hypothesis)."""

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st

from agents.overcooked.engine import (
    DIRECTION_DX,
    DIRECTION_DY,
    DISH,
    INTERACT,
    NOTHING,
    ONION,
    SOUP,
    SOUP_ONIONS,
    TOMATO,
    Engine,
)
from agents.overcooked.layouts import (
    DISH_DISPENSER,
    ONION_DISPENSER,
    PAPER_LAYOUTS,
    POT,
    SERVING,
    load_layout,
)

ENGINES = {(name, rules): Engine(load_layout(name), rules=rules, horizon=10**6)
           for name in PAPER_LAYOUTS for rules in ("paper", "overcooked-ai")}
engine_keys = st.sampled_from(sorted(ENGINES))
seeds = st.integers(0, 2**32 - 1)


def _inventory(engine, state):
    """Onions anywhere (loose, held, in soups) and dishes anywhere (a soup off the pot sits in a dish)."""
    onions = (state.held == ONION).sum(axis=1) + (state.cell_obj == ONION).sum(axis=(1, 2))
    onions += (state.held_soup[..., SOUP_ONIONS] * (state.held == SOUP)).sum(axis=1)
    onions += (state.cell_soup[..., SOUP_ONIONS] * (state.cell_obj == SOUP)).sum(axis=(1, 2))
    dishes = (state.held == DISH).sum(axis=1) + (state.cell_obj == DISH).sum(axis=(1, 2))
    dishes += (state.held == SOUP).sum(axis=1)
    dishes += ((state.cell_obj == SOUP) & (engine.layout.terrain != POT)).sum(axis=(1, 2))
    return onions, dishes


def _faced(engine, state, b, i):
    x = state.pos[b, i, 0] + DIRECTION_DX[state.ori[b, i]]
    y = state.pos[b, i, 1] + DIRECTION_DY[state.ori[b, i]]
    return engine.layout.terrain[y, x]


@settings(max_examples=40, deadline=None)
@given(key=engine_keys, seed=seeds)
def test_players_never_overlap_or_leave_the_floor(key, seed):
    engine = ENGINES[key]
    rng = np.random.default_rng(seed)
    state = engine.random_state(8, rng)
    for _ in range(60):
        state = engine.step(state, rng.integers(0, 6, size=(8, 2))).state
        engine.check_state(state)


@settings(max_examples=40, deadline=None)
@given(key=engine_keys, seed=seeds)
@example(key=("asymmetric_advantages", "overcooked-ai"), seed=91)  # game 0 starts 6 steps before the horizon
def test_objects_appear_only_at_dispensers_and_vanish_only_when_served(key, seed):
    engine = ENGINES[key]
    rng = np.random.default_rng(seed)
    state = engine.random_state(8, rng)
    for _ in range(60):
        actions = rng.choice(6, size=(8, 2), p=[0.15, 0.15, 0.15, 0.15, 0.1, 0.3])
        result = engine.step(state, actions)
        before, after = _inventory(engine, state), _inventory(engine, result.state)
        for b in range(8):
            if result.done[b]:  # the horizon reset this game: it starts again with no objects at all
                assert after[0][b] == 0 and after[1][b] == 0
                continue
            took_onion = took_dish = served_onions = served = 0
            for i in range(2):
                if actions[b, i] != INTERACT:
                    continue
                faced = _faced(engine, state, b, i)
                got = result.state.held[b, i]
                if state.held[b, i] == NOTHING and faced == ONION_DISPENSER and got == ONION:
                    took_onion += 1
                if state.held[b, i] == NOTHING and faced == DISH_DISPENSER and got == DISH:
                    took_dish += 1
                if state.held[b, i] == SOUP and faced == SERVING and got == NOTHING:
                    served += 1
                    served_onions += state.held_soup[b, i, SOUP_ONIONS]
            assert after[0][b] - before[0][b] == took_onion - served_onions
            assert after[1][b] - before[1][b] == took_dish - served
        assert not np.any(result.state.held == TOMATO)  # no tomato dispenser on these layouts
        state = result.state


@settings(max_examples=30, deadline=None)
@given(key=engine_keys, seed=seeds, batch=st.integers(1, 12))
def test_a_batched_step_equals_single_steps_and_leaves_its_input_alone(key, seed, batch):
    engine = ENGINES[key]
    rng = np.random.default_rng(seed)
    state = engine.random_state(batch, rng)
    for _ in range(20):
        actions = rng.integers(0, 6, size=(batch, 2))
        frozen = state.copy()
        result = engine.step(state, actions)
        assert state.equals(frozen)
        for b in range(batch):
            single = engine.step(state.index(b), actions[b:b + 1])
            assert single.state.equals(result.state.index(b))
            assert np.array_equal(single.sparse_reward[0], result.sparse_reward[b])
            assert np.array_equal(single.events[0], result.events[b])
        state = result.state
