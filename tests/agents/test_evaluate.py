"""The evaluation harness: exact scores on a tiny inline layout, seat swapping, summary arithmetic."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from agents.evaluate import (
    LABOUR_TASKS,
    Contestant,
    crossplay_matrix,
    evaluate,
    handovers_markdown,
    labour_markdown,
    mean_and_se,
    parse_layouts,
    plan,
    summarise,
    table2_markdown,
    train_hours,
)
from agents.overcooked.engine import EAST, INTERACT, NORTH, SOUTH, STAY, WEST, Engine, State
from agents.overcooked.layouts import Layout, LayoutError, parse_grid
from agents.play import PerGameSessions, counter_exchanges, open_batched_session, play_games
from agents.policy import Policy, PolicyInfo, PolicySession, ScriptedPolicy

# Player 1 cooks alone: onions west of (1,1), the pot north of it, dishes south of (1,2),
# the serving counter east of (3,1). Player 2 starts at (3,2), out of the way.
TINY = parse_grid("""
XPXXX
O1  S
X  2X
XDXXX
""", name="tiny")

# One soup, start to delivery and back, from (1,1) facing any way: 39 steps, delivery on step 37.
COOK_CYCLE = ([WEST, INTERACT, NORTH, INTERACT] * 3  # three onions: cooking starts with the third
              + [SOUTH, SOUTH, INTERACT, NORTH, NORTH]  # fetch a dish, face the pot again
              + [STAY] * 15  # the soup is ready 20 ticks after the third onion
              + [INTERACT]  # take the soup
              + [EAST, EAST, EAST, INTERACT]  # walk to (3,1), face the serving counter, deliver
              + [WEST, WEST])  # back to (1,1)


class _CycleSession(PolicySession):
    def __init__(self, actions: list[int], log: list[tuple[int, tuple[int, int]]] | None, seat: int) -> None:
        self.actions = actions
        self.t = 0
        self.log = log
        self.seat = seat

    def act(self, state: State, partner_last_action: int | None) -> int:
        if self.log is not None and self.t == 0:
            x, y = (int(v) for v in state.pos[0, self.seat])
            self.log.append((self.seat, (x, y)))
        action = self.actions[self.t % len(self.actions)]
        self.t += 1
        return action


class CyclePolicy(Policy):
    """Repeats a fixed action cycle; per-game sessions only (so the harness uses its fallback)."""

    def __init__(self, actions: list[int], log: list[tuple[int, tuple[int, int]]] | None = None) -> None:
        self.actions = actions
        self.log = log
        self.info = PolicyInfo(name="cycle", algorithm="scripted", layout=None)

    def session(self, *, layout: Layout, seat: int, seed: int = 0) -> PolicySession:
        return _CycleSession(self.actions, self.log, seat)


class _StayPredictor(PolicySession):
    partner_prediction = np.array([0.0, 0.0, 0.0, 0.0, 1.0, 0.0])  # always "the partner stays"

    def act(self, state: State, partner_last_action: int | None) -> int:
        return STAY


class StayPredictorPolicy(Policy):
    info = PolicyInfo(name="predictor", algorithm="e3t", layout=None)

    def session(self, *, layout: Layout, seat: int, seed: int = 0) -> PolicySession:
        return _StayPredictor()


def contestant(name: str, policy: Policy, method: str | None = None) -> Contestant:
    return Contestant(name=name, method=method or name, layout=None, policy=policy)


def run_pair(agent: Contestant, partner: Contestant, *, seats: tuple[int, ...], episodes: int = 2,
             horizon: int = 400, seeds: tuple[int, ...] = (0,)) -> pd.DataFrame:
    tasks = plan([agent], [partner], layouts=["tiny"], seats=seats, seeds=seeds)
    return evaluate(tasks, episodes=episodes, horizon=horizon, layout_objects={"tiny": TINY}).games


def test_a_cook_cycle_with_a_partner_that_stays_scores_exactly_ten_soups_in_400_steps() -> None:
    games = run_pair(contestant("cook", CyclePolicy(COOK_CYCLE)), contestant("stay", ScriptedPolicy("stay")),
                     seats=(0,), episodes=3)
    # Deliveries on steps 39k + 37 <= 400: k = 0..9.
    assert games["sparse_return"].tolist() == [200.0, 200.0, 200.0]
    assert games[["agent", "partner", "layout", "seat", "seed"]].drop_duplicates().values.tolist() == [
        ["cook", "stay", "tiny", 0, 0]]
    assert games["episode"].tolist() == [0, 1, 2]


def test_a_shorter_horizon_counts_only_the_soups_delivered_in_time() -> None:
    games = run_pair(contestant("cook", CyclePolicy(COOK_CYCLE)), contestant("stay", ScriptedPolicy("stay")),
                     seats=(0,), horizon=100)
    assert games["sparse_return"].tolist() == [40.0, 40.0]  # steps 37 and 76


def test_each_role_is_credited_with_the_sub_tasks_it_did() -> None:
    cook, stay = contestant("cook", CyclePolicy(COOK_CYCLE)), contestant("stay", ScriptedPolicy("stay"))
    # Ten 39-step cycles, and the eleventh's first two onions by step 400; its dish would come at 404.
    # The cook never uses a counter.
    cook_counts = [32, 10, 10, 10, 0, 0]
    as_agent = run_pair(cook, stay, seats=(0,), episodes=1).iloc[0]
    assert [as_agent[f"agent_{task}"] for task in LABOUR_TASKS] == cook_counts
    assert [as_agent[f"partner_{task}"] for task in LABOUR_TASKS] == [0] * 6
    # The cook as the partner, in seat 0, while the evaluated agent stays in seat 1.
    as_partner = run_pair(stay, cook, seats=(1,), episodes=1).iloc[0]
    assert [as_partner[f"agent_{task}"] for task in LABOUR_TASKS] == [0] * 6
    assert [as_partner[f"partner_{task}"] for task in LABOUR_TASKS] == cook_counts
    games = pd.concat([run_pair(cook, stay, seats=(0,), episodes=1), run_pair(stay, cook, seats=(1,), episodes=1)])
    table = labour_markdown(games)
    assert ("| cook | stay | tiny | 0 | 200.0 | 32.00 | 10.00 | 10.00 | 10.00 | 0.00 | 0.00 | "
            "0.00 | 0.00 | 0.00 | 0.00 | 0.00 | 0.00 |") in table
    assert ("| stay | cook | tiny | 1 | 200.0 | 0.00 | 0.00 | 0.00 | 0.00 | 0.00 | 0.00 | "
            "32.00 | 10.00 | 10.00 | 10.00 | 0.00 | 0.00 |") in table
    # An older games.csv without the counter columns still gets the tasks it has.
    older = labour_markdown(games.drop(columns=[c for c in games.columns if "counter" in c]))
    assert "| cook | stay | tiny | 0 | 200.0 | 32.00 | 10.00 | 10.00 | 10.00 | 0.00 | 0.00 | 0.00 | 0.00 |" in older
    assert "counter" not in older
    assert labour_markdown(pd.DataFrame({"agent": ["a"], "sparse_return": [1.0]})) == ""  # no labour columns at all


# From (1,1): take an onion, step south to (1,2), turn west to face the counter at (0,2), put the
# onion down, take it back, step north again. Later cycles still hold the onion, so the dispenser
# gives nothing: one put and one take per 7-step cycle.
COUNTER_CYCLE = [WEST, INTERACT, SOUTH, WEST, INTERACT, INTERACT, NORTH]


def test_objects_put_on_and_taken_from_counters_are_counted_per_role() -> None:
    juggler, stay = contestant("juggler", CyclePolicy(COUNTER_CYCLE)), contestant("stay", ScriptedPolicy("stay"))
    for seats, role in (((0,), "agent"), ((1,), "partner")):
        agent, partner = (juggler, stay) if role == "agent" else (stay, juggler)
        row = run_pair(agent, partner, seats=seats, episodes=2, horizon=70).iloc[0]
        other = "partner" if role == "agent" else "agent"
        assert (row[f"{role}_counter_puts"], row[f"{role}_counter_takes"]) == (10, 10)
        assert (row[f"{other}_counter_puts"], row[f"{other}_counter_takes"]) == (0, 0)
        assert row[f"{role}_ingredients_potted"] == 0


def test_a_counter_exchange_says_which_way_the_object_went() -> None:
    engine = Engine(TINY, horizon=400, auto_reset=False)
    state = engine.reset(1)
    seen = []
    for action in COUNTER_CYCLE[:6]:
        actions = np.array([[action, STAY]])
        after = engine.step(state, actions).state
        seen.append(counter_exchanges(engine, state, actions, after.held)[0].tolist())
        state = after
    nothing = [[0, 0], [0, 0]]
    # taking from the onion dispenser is not a counter exchange; then put (0), then take (1)
    assert seen == [nothing, nothing, nothing, nothing, [[1, 0], [0, 0]], [[0, 1], [0, 0]]]


def test_seats_are_really_swapped() -> None:
    log: list[tuple[int, tuple[int, int]]] = []
    games = run_pair(contestant("cook", CyclePolicy(COOK_CYCLE, log)), contestant("stay", ScriptedPolicy("stay")),
                     seats=(0, 1), episodes=1)
    # In seat 1 the cook starts on player 2's cell and its cycle no longer fits the kitchen.
    assert log == [(0, (1, 1)), (1, (3, 2))]
    by_seat = games.set_index("seat")["sparse_return"]
    assert by_seat[0] == 200.0
    # Seat 1 equals a plain engine loop with the cycle in the second column of the joint action.
    engine = Engine(TINY, horizon=400, auto_reset=False)
    state, total = engine.reset(1), 0.0
    for t in range(400):
        result = engine.step(state, np.array([[STAY, COOK_CYCLE[t % len(COOK_CYCLE)]]]))
        total += float(result.sparse_reward.sum())
        state = result.state
    assert by_seat[1] == total
    assert by_seat[1] != by_seat[0]


def test_the_batched_path_and_the_per_game_fallback_play_the_same_games() -> None:
    engine = Engine(TINY, horizon=120, auto_reset=False)
    cook = CyclePolicy(COOK_CYCLE)
    fallback = open_batched_session(cook, layout=TINY, seat=0, batch_size=4, seed=0)
    assert isinstance(fallback, PerGameSessions)
    stay = open_batched_session(ScriptedPolicy("stay"), layout=TINY, seat=1, batch_size=4, seed=0)
    assert not isinstance(stay, PerGameSessions)
    result = play_games(engine, (fallback, stay), 4)
    assert result.sparse_return.tolist() == [60.0] * 4  # steps 37, 76, 115
    assert result.prediction_hits is None


def test_evaluation_is_deterministic_given_a_seed() -> None:
    agent = contestant("random_a", ScriptedPolicy("random"), "random")
    partner = contestant("random_b", ScriptedPolicy("random"), "random")
    tasks = plan([agent], [partner], layouts=["cramped_room"], seats=(0, 1), seeds=(3,))
    first = evaluate(tasks, episodes=4, horizon=60).games
    again = evaluate(tasks, episodes=4, horizon=60).games
    pd.testing.assert_frame_equal(first, again)
    # And the random streams themselves repeat: same seed, same actions.
    state = Engine(TINY).reset(8)
    a = open_batched_session(ScriptedPolicy("random"), layout=TINY, seat=0, batch_size=8, seed=5)
    b = open_batched_session(ScriptedPolicy("random"), layout=TINY, seat=0, batch_size=8, seed=5)
    last = np.full(8, -1)
    assert np.array_equal(a.act_batch(state, last), b.act_batch(state, last))


def test_partner_prediction_accuracy_is_scored_against_the_partners_real_actions() -> None:
    predictor = contestant("predictor", StayPredictorPolicy(), "e3t")
    always_stays = run_pair(predictor, contestant("stay", ScriptedPolicy("stay")), seats=(0, 1), horizon=50)
    assert always_stays["partner_pred_accuracy"].tolist() == [1.0] * 4
    cook = run_pair(predictor, contestant("cook", CyclePolicy(COOK_CYCLE)), seats=(1,), horizon=39, episodes=1)
    assert cook["partner_pred_accuracy"].tolist() == [15 / 39]  # the cycle stays on 15 of its 39 steps
    no_predictions = run_pair(contestant("stay", ScriptedPolicy("stay")), predictor, seats=(0,), horizon=10)
    assert no_predictions["partner_pred_accuracy"].isna().all()


def test_pairs_are_planned_only_where_both_play_the_layout() -> None:
    stay = ScriptedPolicy("stay")
    a = Contestant(name="a", method="sp", layout="cramped_room", policy=stay)
    p_cr = Contestant(name="h_proxy", method="h_proxy", layout="cramped_room", policy=stay)
    p_cc = Contestant(name="h_proxy", method="h_proxy", layout="counter_circuit", policy=stay)
    tasks = plan([a], [p_cr, p_cc], layouts=["cramped_room", "counter_circuit"], seats=(0, 1), seeds=(0, 1))
    assert [(t.layout, t.partner.layout, t.seat, t.seed) for t in tasks] == [
        ("cramped_room", "cramped_room", 0, 0), ("cramped_room", "cramped_room", 0, 1),
        ("cramped_room", "cramped_room", 1, 0), ("cramped_room", "cramped_room", 1, 1)]


def _games(rows: list[tuple[str, str, str, int, float]]) -> pd.DataFrame:
    return pd.DataFrame([{"agent": agent, "agent_method": "m", "partner": "h_proxy", "partner_method": "h_proxy",
                          "layout": layout, "seat": seat, "seed": 0, "episode": 0, "sparse_return": value,
                          "partner_pred_accuracy": math.nan, "agent_train_hours": 1.0}
                         for agent, layout, _, seat, value in rows])


def test_the_summary_takes_mean_and_standard_error_over_seeds_per_layout_and_averages_layouts() -> None:
    games = _games([
        # agent checkpoint (= training seed), layout, -, seat, return
        ("a0", "L1", "", 0, 10.0), ("a0", "L1", "", 1, 20.0),  # a0 on L1: 15
        ("a1", "L1", "", 0, 30.0), ("a1", "L1", "", 1, 30.0),  # a1 on L1: 30
        ("a0", "L2", "", 0, 0.0), ("a0", "L2", "", 1, 0.0),  # a0 on L2: 0
        ("a1", "L2", "", 0, 40.0), ("a1", "L2", "", 1, 20.0),  # a1 on L2: 30
    ])
    summary = summarise(games, layouts=["L1", "L2"]).set_index("layout")
    # L1: mean(15, 30) = 22.5; sample sd = 15 / sqrt(2) = 10.607; se = sd / sqrt(2) = 7.5
    assert summary.loc["L1", "mean"] == pytest.approx(22.5)
    assert summary.loc["L1", "se"] == pytest.approx(7.5)
    assert summary.loc["L1", "n_seeds"] == 2
    # L2: mean(0, 30) = 15; se = (30 / sqrt(2)) / sqrt(2) = 15
    assert summary.loc["L2", "mean"] == pytest.approx(15.0)
    assert summary.loc["L2", "se"] == pytest.approx(15.0)
    # Average: (22.5 + 15) / 2 = 18.75; se = sqrt(7.5^2 + 15^2) / 2 = 8.3853
    assert summary.loc["average", "mean"] == pytest.approx(18.75)
    assert summary.loc["average", "se"] == pytest.approx(math.sqrt(7.5**2 + 15**2) / 2)
    table = table2_markdown(summarise(games, layouts=["L1", "L2"]), {"m": 1.5}, layouts=["L1", "L2"])
    assert "| m | 1.5 | 22.5 ± 7.5 | 15.0 ± 15.0 | 18.8 ± 8.4 |" in table


def test_mean_and_se_of_one_value_has_no_error_and_ignores_missing_values() -> None:
    assert mean_and_se([4.0]) == (4.0, pytest.approx(math.nan, nan_ok=True))
    mean, se = mean_and_se([1.0, 2.0, 3.0, math.nan])
    assert mean == 2.0
    assert se == pytest.approx(1.0 / math.sqrt(3))


def test_a_method_missing_a_layout_gets_no_average() -> None:
    games = _games([("a0", "L1", "", 0, 10.0), ("a1", "L1", "", 0, 20.0)])
    summary = summarise(games, layouts=["L1", "L2"])
    assert summary["layout"].tolist() == ["L1"]


def test_crossplay_is_normalised_by_the_best_pairing() -> None:
    rows = []
    for agent, partner, value in [("e3t", "e3t", 100.0), ("e3t", "sp", 50.0), ("sp", "e3t", 25.0),
                                  ("sp", "sp", 80.0)]:
        rows.append({"agent_method": agent, "partner_method": partner, "layout": "L1", "sparse_return": value})
    games = pd.DataFrame(rows)
    matrix = crossplay_matrix(games, layout="L1", normalise="max")
    assert matrix.loc["e3t", "sp"] == 0.5 and matrix.loc["sp", "e3t"] == 0.25 and matrix.loc["sp", "sp"] == 0.8
    by_self = crossplay_matrix(games, layout="L1", normalise="self")
    assert by_self.loc["sp", "e3t"] == pytest.approx(25 / 80)


def test_training_hours_are_read_from_header_metrics() -> None:
    assert train_hours({"train_hours": 1.5}) == 1.5
    assert train_hours({"wall_time_s": 7200}) == 2.0
    assert train_hours({"loss": 0.1}) is None


def test_a_wrong_layout_name_lists_the_valid_ones() -> None:
    with pytest.raises(LayoutError, match="cramped_room"):
        parse_layouts(["cramped_rom"])
    assert parse_layouts(["all"])[0] == "cramped_room"
    assert parse_layouts(["random0"]) == ["forced_coordination"]


def test_e3t_policies_play_the_same_games_batched_as_in_per_game_server_sessions() -> None:
    e3t_policy = pytest.importorskip("agents.e3t_policy")
    networks = pytest.importorskip("agents.networks")
    import torch

    from agents.overcooked.encoding import LOSSLESS_CHANNELS
    torch.manual_seed(0)
    config = networks.NetworkConfig(in_channels=LOSSLESS_CHANNELS, height=TINY.height, width=TINY.width)
    policy = e3t_policy.E3TPolicy(policy_net=networks.PolicyNet(config), predictor=networks.PartnerPredictor(config),
                                  layout=TINY, deterministic=True)
    engine = Engine(TINY, horizon=30, auto_reset=False)
    partner = CyclePolicy(COOK_CYCLE)
    batched = open_batched_session(policy, layout=TINY, seat=1, batch_size=3, seed=0)
    assert isinstance(batched, e3t_policy.E3TBatched)
    runs = []
    for e3t_side in (Recording(batched), Recording(PerGameSessions(policy, layout=TINY, seat=1, batch_size=3,
                                                                   seed=0))):
        cook = open_batched_session(partner, layout=TINY, seat=0, batch_size=3, seed=0)
        runs.append((play_games(engine, (cook, e3t_side), 3), np.stack(e3t_side.actions)))
    (fast, fast_actions), (slow, slow_actions) = runs
    assert np.array_equal(fast_actions, slow_actions)
    assert fast.prediction_hits is not None and slow.prediction_hits is not None
    assert np.array_equal(fast.prediction_hits, slow.prediction_hits)
    assert np.array_equal(fast.sparse_return, slow.sparse_return)
    assert fast.prediction_counts is not None and fast.prediction_counts[:, 1].tolist() == [30, 30, 30]


class Recording:
    """Wraps a batched session and keeps every action it took."""

    def __init__(self, inner: object) -> None:
        self.inner = inner
        self.actions: list[np.ndarray] = []

    def act_batch(self, state: State, partner_last_actions: np.ndarray) -> np.ndarray:
        actions = self.inner.act_batch(state, partner_last_actions)  # type: ignore[attr-defined]
        self.actions.append(actions)
        return actions

    @property
    def partner_prediction(self) -> np.ndarray | None:
        return getattr(self.inner, "partner_prediction", None)


def _cli(argv: list[str]) -> int:
    import argparse

    from agents.evaluate import add_arguments, run

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return run(parser.parse_args(argv))


def test_the_evaluate_command_writes_the_tidy_csv_and_the_summary(tmp_path, capsys) -> None:
    out = tmp_path / "eval"
    code = _cli(["--agents", "stay", "random", "--partners", "agents", "--layouts", "cramped_room", "--episodes", "2",
                 "--horizon", "20", "--seats", "both", "--out", str(out), "--no-progress"])
    assert code == 0
    games = pd.read_csv(out / "games.csv")
    assert list(games.columns[:9]) == ["agent", "agent_method", "partner", "partner_method", "layout", "seat",
                                       "seed", "episode", "sparse_return"]
    assert len(games) == 2 * 2 * 2 * 2  # agents x partners x seats x episodes
    assert (out / "summary.csv").is_file() and (out / "summary.md").is_file() and (out / "crossplay.png").is_file()
    assert (out / "labour.md").read_text().startswith("# Who did what")
    assert "games/s" in capsys.readouterr().out
    (out / "summary.csv").unlink()
    assert _cli(["--from-games", str(out / "games.csv"), "--layouts", "cramped_room", "--out", str(out)]) == 0
    assert pd.read_csv(out / "summary.csv")["n_seeds"].tolist() == [1] * 4  # 2 methods x 2 partner methods


def test_the_evaluate_command_rejects_a_wrong_layout_with_the_valid_ones(tmp_path, capsys) -> None:
    code = _cli(["--agents", "stay", "--partners", "stay", "--layouts", "cramped", "--out", str(tmp_path)])
    assert code == 2
    assert "known layouts: asymmetric_advantages" in capsys.readouterr().err


def test_checkpoints_of_one_name_from_two_folders_are_told_apart_by_their_folder(tmp_path) -> None:
    import shutil

    from agents.evaluate import resolve

    shipped = "agents/checkpoints/sp_cramped_room_s0.safetensors"
    for folder in ("before", "after", "deep/after"):
        (tmp_path / folder).mkdir(parents=True)
        shutil.copyfile(shipped, tmp_path / folder / "sp_cramped_room_s0.safetensors")
    before, after = tmp_path / "before", tmp_path / "after"
    agents = resolve([str(before), str(after), shipped, f"{after}/../after/sp_cramped_room_s0.safetensors"],
                     layouts=["cramped_room"])
    assert sorted(a.name for a in agents) == ["after/sp_cramped_room_s0", "before/sp_cramped_room_s0",
                                              "checkpoints/sp_cramped_room_s0"]  # the same file twice is one
    assert [a.name for a in resolve([str(before)], layouts=["cramped_room"])] == ["sp_cramped_room_s0"]
    with pytest.raises(ValueError, match="both called 'after/sp_cramped_room_s0'"):
        resolve([str(after), str(tmp_path / "deep" / "after")], layouts=["cramped_room"])


def test_the_committed_h_proxies_load_for_all_five_layouts_and_match_the_manifest() -> None:
    from agents.bc import CHECKPOINT_DIR, read_manifest
    from agents.checkpoint import file_sha256
    from agents.evaluate import resolve
    from agents.overcooked.layouts import PAPER_LAYOUTS

    proxies = resolve(["h_proxy"], layouts=PAPER_LAYOUTS)
    assert [p.layout for p in proxies] == list(PAPER_LAYOUTS)
    assert {p.method for p in proxies} == {"h_proxy"}
    manifest = {e["name"]: e for e in read_manifest()}
    for split, role in (("test", "h_proxy"), ("train", "bc_train")):
        for layout in PAPER_LAYOUTS:
            entry = manifest[f"{role}_{layout}"]
            assert entry["split"] == split and entry["layout"] == layout
            assert entry["sha256"] == file_sha256(CHECKPOINT_DIR / entry["file"])


def test_the_figures_are_drawn_from_the_games_table(tmp_path) -> None:
    from agents import plots

    rows = []
    for method, steps, acc in [("e3t", 1000, 0.3), ("e3t", 2000, 0.5), ("sp", 1000, math.nan)]:
        for partner in ("h_proxy", "e3t", "sp"):
            for layout in ("L1", "L2"):
                rows.append({"agent": f"{method}_{steps}", "agent_method": method, "partner": partner,
                             "partner_method": partner, "layout": layout, "seat": 0, "seed": 0, "episode": 0,
                             "sparse_return": float(steps // 100), "partner_pred_accuracy": acc,
                             "agent_train_hours": 1.0, "agent_steps": steps})
    games = pd.DataFrame(rows)
    summary = summarise(games, layouts=["L1", "L2"])
    prediction = summarise(games, layouts=["L1", "L2"], value="partner_pred_accuracy")
    written = plots.write_all(games, summary, prediction, out=tmp_path, layouts=["L1", "L2"], normalise="max")
    assert sorted(p.name for p in written) == ["bars.png", "crossplay.png", "prediction.png",
                                               "prediction_steps.png"]
    assert all(p.stat().st_size > 1000 for p in written)


def test_hand_overs_are_credited_to_the_counter_and_averaged_over_seed_units() -> None:
    juggler, stay = contestant("juggler", CyclePolicy(COUNTER_CYCLE), "j"), contestant("stay", ScriptedPolicy("stay"))
    idle = contestant("idle", ScriptedPolicy("stay"), "j")  # same method as the juggler, never uses a counter
    tasks = plan([juggler, idle], [stay], layouts=["tiny"], seats=(0,), seeds=(0,))
    result = evaluate(tasks, episodes=2, horizon=70, layout_objects={"tiny": TINY})
    rows = result.handovers
    # Only the juggler's counter west of (1,2) saw traffic: 10 puts and 10 takes a game.
    used = rows[["agent", "role", "x", "y", "puts", "takes"]].values.tolist()
    assert used == [["juggler", "agent", 0, 2, 10.0, 10.0]]
    text = handovers_markdown(rows, result.games, {"tiny": TINY})
    assert "| method | partner | seat | role | 0,2 |" in text
    # the two agents of method "j" average to 5 / 5: the idle one counts as zero
    assert "| j | stay | 0 | agent | 5.0 / 5.0 |" in text
    assert "| j | stay | 0 | partner |  |" in text
    assert handovers_markdown(rows.iloc[:0], result.games) == ""


def test_forked_workers_play_the_same_games_in_the_same_order_as_one_process(tmp_path) -> None:
    from agents.eval_cache import EvalCache
    from agents.evaluate import resolve

    agents = resolve(["agents/checkpoints/e3t_cramped_room_eps0.5_s0.safetensors", "random"], layouts=["cramped_room"])
    partners = resolve(["h_proxy", "stay"], layouts=["cramped_room"])
    tasks = plan(agents, partners, layouts=["cramped_room"], seats=(0, 1), seeds=(0,))
    serial = evaluate(tasks, episodes=3, horizon=100)
    cache = EvalCache(tmp_path / "cache")
    forked = evaluate(tasks, episodes=3, horizon=100, workers=3, cache=cache)
    pd.testing.assert_frame_equal(serial.games, forked.games)
    pd.testing.assert_frame_equal(serial.handovers, forked.handovers)
    assert serial.games["sparse_return"].sum() > 0  # the E3T agent and H_proxy cook in 100 steps
    evaluate(tasks, episodes=3, horizon=100, workers=3, cache=cache)  # the workers' batches were stored
    assert (cache.misses, cache.hits) == (len(tasks), len(tasks))
    with pytest.raises(ValueError, match="workers"):
        evaluate(tasks, episodes=3, workers=0)
