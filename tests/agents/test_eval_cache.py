"""The evaluation cache: unchanged batches are read back, and any change to what decides a game replays it."""

from __future__ import annotations

import dataclasses
import shutil
import time
from pathlib import Path

import pandas as pd
import pytest

import agents.evaluate as harness
from agents.e3t import SHIPPED_DIR
from agents.eval_cache import EvalCache
from agents.evaluate import Contestant, evaluate, plan, resolve

SP = SHIPPED_DIR / "sp_cramped_room_s0.safetensors"
E3T = SHIPPED_DIR / "e3t_cramped_room_eps0.5_s0.safetensors"


def _contestants(tmp_path: Path) -> tuple[list[Contestant], list[Contestant]]:
    agent = tmp_path / "agent.safetensors"
    shutil.copy(SP, agent)
    return resolve([str(agent)], layouts=["cramped_room"]), resolve(["stay", "random"], layouts=["cramped_room"])


def _evaluate(agents, partners, cache: EvalCache | None, *, episodes: int = 2) -> pd.DataFrame:
    tasks = plan(agents, partners, layouts=["cramped_room"], seats=(0, 1), seeds=(0,))
    return evaluate(tasks, episodes=episodes, horizon=30, cache=cache).games


def _no_play(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*args, **kwargs):
        raise AssertionError("a cached batch was played again")
    monkeypatch.setattr(harness, "play_games", refuse)


def test_a_second_evaluation_reads_every_batch_back_and_gives_the_same_games(tmp_path, monkeypatch) -> None:
    agents, partners = _contestants(tmp_path)
    cache = EvalCache(tmp_path / "cache")
    played = _evaluate(agents, partners, cache)
    assert (cache.hits, cache.misses) == (0, 4)  # 2 partners x 2 seats
    _no_play(monkeypatch)
    again = EvalCache(tmp_path / "cache")
    read = _evaluate(agents, partners, again)
    assert (again.hits, again.misses) == (4, 0)
    pd.testing.assert_frame_equal(read, played, check_dtype=False)
    assert list(read.columns) == harness.GAME_COLUMNS


def test_a_renamed_agent_keeps_its_games_under_its_new_name(tmp_path, monkeypatch) -> None:
    agents, partners = _contestants(tmp_path)
    _evaluate(agents, partners, EvalCache(tmp_path / "cache"))
    _no_play(monkeypatch)
    renamed = [dataclasses.replace(agents[0], name="renamed", method="other")]
    read = _evaluate(renamed, partners, EvalCache(tmp_path / "cache"))
    assert set(read["agent"]) == {"renamed"} and set(read["agent_method"]) == {"other"}


def test_changed_weights_or_settings_miss_and_are_played(tmp_path) -> None:
    agents, partners = _contestants(tmp_path)
    _evaluate(agents, partners, EvalCache(tmp_path / "cache"))
    more_games = EvalCache(tmp_path / "cache")
    assert len(_evaluate(agents, partners, more_games, episodes=3)) == 4 * 3
    assert more_games.misses == 4
    shutil.copy(E3T, agents[0].path)  # same path and name, other weights
    new_weights = EvalCache(tmp_path / "cache")
    _evaluate(resolve([agents[0].path], layouts=["cramped_room"]), partners, new_weights)
    assert (new_weights.hits, new_weights.misses) == (0, 4)


def test_a_corrupt_entry_is_played_again_and_rewritten(tmp_path) -> None:
    agents, partners = _contestants(tmp_path)
    cache = EvalCache(tmp_path / "cache")
    played = _evaluate(agents, partners[:1], cache)
    for entry in (tmp_path / "cache").glob("*.games.csv"):
        entry.write_text("not,the,games\n1,2,3\n")
    repaired = EvalCache(tmp_path / "cache")
    pd.testing.assert_frame_equal(_evaluate(agents, partners[:1], repaired), played, check_dtype=False)
    assert repaired.misses == 2
    after = EvalCache(tmp_path / "cache")
    _evaluate(agents, partners[:1], after)
    assert (after.hits, after.misses) == (2, 0)


def test_a_policy_built_in_code_is_never_cached(tmp_path) -> None:
    from tests.agents.test_evaluate import COOK_CYCLE, CyclePolicy

    cycle = Contestant(name="cycle", method="cycle", layout=None, policy=CyclePolicy(COOK_CYCLE))
    cache = EvalCache(tmp_path / "cache")
    _evaluate([cycle], resolve(["stay"], layouts=["cramped_room"]), cache)
    assert not (tmp_path / "cache").exists() and (cache.hits, cache.misses) == (0, 0)


def test_the_evaluate_command_says_what_it_read_from_the_cache(tmp_path, capsys) -> None:
    from tests.agents.test_evaluate import _cli

    argv = ["--agents", "stay", "--partners", "random", "--layouts", "cramped_room", "--episodes", "2",
            "--horizon", "20", "--out", str(tmp_path / "eval"), "--no-progress", "--cache", str(tmp_path / "c")]
    assert _cli(argv) == 0 and "games/s" in capsys.readouterr().out
    assert _cli(argv) == 0
    out = capsys.readouterr().out
    assert "2 of 2 evaluation batches read from" in out and "games/s" not in out
    assert _cli([*argv, "--no-cache"]) == 0 and "games/s" in capsys.readouterr().out


def test_packed_entries_unpack_into_an_empty_cache_and_are_read_back_without_playing(tmp_path, monkeypatch) -> None:
    agents, partners = _contestants(tmp_path)
    first = EvalCache(tmp_path / "cache")
    played = _evaluate(agents, partners, first)
    assert first.pack(tmp_path / "packed", since=0) == 4
    fresh = EvalCache(tmp_path / "fresh")
    assert fresh.unpack(tmp_path / "packed") == 4
    assert fresh.unpack(tmp_path / "packed") == 0  # nothing the cache already holds is written twice
    _no_play(monkeypatch)
    read = _evaluate(agents, partners, EvalCache(tmp_path / "fresh"))
    pd.testing.assert_frame_equal(read, played, check_dtype=False)


def test_packing_the_same_games_twice_gives_the_same_bytes(tmp_path) -> None:
    """The pack is committed: a redraw that changes no game must leave it byte for byte, whatever the
    (unique) temporary file it was written through was called."""
    agents, partners = _contestants(tmp_path)
    cache = EvalCache(tmp_path / "cache")
    _evaluate(agents, partners, cache)
    cache.pack(tmp_path / "a", since=0)
    time.sleep(1.1)  # a gzip header dated by the clock would now differ
    cache.pack(tmp_path / "b", since=0)
    for name in ("games.csv.gz", "handovers.csv.gz"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


def test_pack_keeps_only_the_entries_used_since_and_unpacked_ones_only_once_read(tmp_path) -> None:
    agents, partners = _contestants(tmp_path)
    _evaluate(agents, partners, EvalCache(tmp_path / "cache"))
    EvalCache(tmp_path / "cache").pack(tmp_path / "packed", since=0)
    fresh = EvalCache(tmp_path / "fresh")
    fresh.unpack(tmp_path / "packed")
    assert fresh.pack(tmp_path / "unused", since=1) == 0  # unpacked, never read
    _evaluate(agents, partners[:1], fresh)  # reads 2 of the 4 (one partner, two seats)
    assert fresh.pack(tmp_path / "used", since=1) == 2
    packed = pd.read_csv(tmp_path / "used" / "games.csv.gz")
    assert set(packed["partner"]) == {partners[0].name} and packed["cache_key"].nunique() == 2


def test_a_corrupt_pack_names_its_folder(tmp_path) -> None:
    (tmp_path / "packed").mkdir()
    for name in ("games.csv.gz", "handovers.csv.gz"):
        (tmp_path / "packed" / name).write_bytes(b"not gzip")
    with pytest.raises(ValueError, match="packed.*cannot be read"):
        EvalCache(tmp_path / "cache").unpack(tmp_path / "packed")


def test_the_key_hashes_the_game_code_and_the_key_format_but_not_the_storage_code(monkeypatch) -> None:
    import agents.eval_cache as eval_cache
    from agents.overcooked.layouts import load_layout

    def key() -> str:
        return EvalCache(Path("unused")).key(agent="file:a", partner="scripted:stay",
                                             layout=load_layout("cramped_room"), seat=0, seed=0, episodes=2, horizon=30)

    hashed = {path.name for path in eval_cache.code_paths()}
    assert {"engine.py", "play.py", "evaluate.py"} <= hashed and "eval_cache.py" not in hashed
    before = key()
    monkeypatch.setattr(eval_cache, "KEY_FORMAT", eval_cache.KEY_FORMAT + 1)
    assert key() != before
    monkeypatch.undo()
    assert key() == before
    monkeypatch.setattr(eval_cache, "code_digest", lambda: "other game code")
    assert key() != before
