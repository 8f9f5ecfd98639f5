"""The agent registry: scripted agents always, checkpoints when they load, a log line when not."""

from __future__ import annotations

import logging

import pytest

from server.registry import AgentRegistry
from tests.server.utils import fake_loader


def test_the_registry_serves_scripted_agents_when_the_checkpoint_folder_is_missing(tmp_path):
    registry = AgentRegistry.from_folder(tmp_path / "missing", loader=fake_loader)
    assert registry.names() == ["random", "stay"]


def test_every_loadable_checkpoint_in_the_folder_and_below_becomes_an_agent(tmp_path):
    (tmp_path / "bc").mkdir()
    (tmp_path / "good_a.safetensors").write_bytes(b"")
    (tmp_path / "bc" / "good_b.safetensors").write_bytes(b"")
    (tmp_path / "notes.txt").write_text("not a checkpoint")
    registry = AgentRegistry.from_folder(tmp_path, loader=fake_loader)
    assert registry.names() == ["good_a", "good_b", "random", "stay"]
    assert registry.refused == []


def test_unfinished_runs_kept_under_partial_are_not_served_and_logged_once_each(tmp_path, caplog):
    run = tmp_path / "partial" / "mep_cramped_room_s0"
    (run / "pool").mkdir(parents=True)
    (run / "good_unfinished.safetensors").write_bytes(b"")
    for member in range(3):
        (run / "pool" / f"good_member{member}.safetensors").write_bytes(b"")
    (tmp_path / "good_finished.safetensors").write_bytes(b"")
    with caplog.at_level(logging.INFO, logger="server.registry"):
        registry = AgentRegistry.from_folder(tmp_path, loader=fake_loader)
    assert registry.names() == ["good_finished", "random", "stay"] and registry.refused == []
    skipped = [r.getMessage() for r in caplog.records if "an unfinished run" in r.getMessage()]
    assert skipped == [f"skipping {run}: an unfinished run (4 checkpoints)"]


def test_a_bad_checkpoint_is_refused_with_a_log_line_naming_it_and_the_others_still_load(tmp_path, caplog):
    (tmp_path / "good_a.safetensors").write_bytes(b"")
    bad = tmp_path / "broken.safetensors"
    bad.write_bytes(b"garbage")
    with caplog.at_level(logging.ERROR, logger="server.registry"):
        registry = AgentRegistry.from_folder(tmp_path, loader=fake_loader)
    assert registry.names() == ["good_a", "random", "stay"]
    assert [r.path for r in registry.refused] == [str(bad)]
    assert any(str(bad) in record.getMessage() and "refused" in record.getMessage() for record in caplog.records)


def test_a_real_corrupt_safetensors_file_is_refused_by_the_checkpoint_loader(tmp_path, caplog):
    checkpoint = pytest.importorskip("agents.checkpoint")
    bad = tmp_path / "e3t_cramped_room.safetensors"
    bad.write_bytes(b"\x00" * 64)
    with caplog.at_level(logging.ERROR, logger="server.registry"):
        registry = AgentRegistry.from_folder(tmp_path, loader=checkpoint.load_policy)
    assert registry.names() == ["random", "stay"]
    assert "CheckpointError" in registry.refused[0].reason
    assert str(bad) in caplog.text


def test_without_a_checkpoint_loader_files_are_refused_and_scripted_agents_served(tmp_path):
    (tmp_path / "good_a.safetensors").write_bytes(b"")
    registry = AgentRegistry.from_folder(tmp_path, loader=None)
    assert registry.names() == ["random", "stay"]
    assert "no checkpoint loader" in registry.refused[0].reason


def test_two_checkpoints_with_the_same_agent_name_keep_the_first(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    (tmp_path / "a" / "good.safetensors").write_bytes(b"")
    (tmp_path / "b" / "good.safetensors").write_bytes(b"")
    registry = AgentRegistry.from_folder(tmp_path, loader=fake_loader)
    assert registry.names() == ["good", "random", "stay"]
    assert "already taken" in registry.refused[0].reason


def test_an_unknown_agent_name_raises_key_error_listing_the_known_ones():
    with pytest.raises(KeyError, match="known agents: random, stay"):
        AgentRegistry().get("e3t")


@pytest.mark.parametrize("protocol", ["paper", "demo"])
def test_the_shipped_protocols_run_with_the_shipped_checkpoints(protocol):
    from agents.e3t import SHIPPED_DIR
    from server.registry import default_loader
    from server.study_agents import resolve_agents
    from study.protocol import load_protocol, shipped_protocols

    registry = AgentRegistry.from_folder(SHIPPED_DIR, loader=default_loader())
    table = resolve_agents(load_protocol(shipped_protocols()[protocol]), registry, agent_map={})
    assert table.missing == ()
    for layout in ("cramped_room", "asymmetric_advantages", "coordination_ring", "counter_circuit"):
        assert table.get("e3t", layout) == f"e3t_{layout}_eps0.5_s0"
        assert table.get("mep", layout) == f"mep_{layout}_s0"
    # eps 0.25 on forced_coordination, and the seed-0 agent of the five there
    assert table.get("e3t", "forced_coordination") == "e3t_forced_coordination_eps0.25_s0"
    assert table.get("mep", "forced_coordination") == "mep_forced_coordination_s0"
