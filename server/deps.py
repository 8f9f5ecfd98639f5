"""Dependency aliases for the routers: the app's settings, database, agents and games (admin auth: ``server.auth``)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Request
from sqlalchemy.orm import Session

from server.config import Settings
from server.db import Database
from server.manager import GameManager
from server.metrics import Metrics
from server.registry import AgentRegistry


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_db(request: Request) -> Database:
    return request.app.state.db


def get_session(request: Request) -> Iterator[Session]:
    """A read session per request (writes go through the database's writer thread)."""
    with request.app.state.db.sessions() as session:
        yield session


def get_registry(request: Request) -> AgentRegistry:
    return request.app.state.registry


def get_games(request: Request) -> GameManager:
    return request.app.state.games


def get_metrics(request: Request) -> Metrics:
    return request.app.state.metrics


SettingsDep = Annotated[Settings, Depends(get_settings)]
DatabaseDep = Annotated[Database, Depends(get_db)]
SessionDep = Annotated[Session, Depends(get_session)]
RegistryDep = Annotated[AgentRegistry, Depends(get_registry)]
GamesDep = Annotated[GameManager, Depends(get_games)]
MetricsDep = Annotated[Metrics, Depends(get_metrics)]
