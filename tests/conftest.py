"""Fixtures for every test: commands that default to a cache under ``runs/`` write to a temporary one."""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True)
def _private_eval_cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("E3T_EVAL_CACHE", str(tmp_path_factory.mktemp("eval_cache")))
