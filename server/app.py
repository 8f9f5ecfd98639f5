"""The FastAPI app factory: ``create_app(settings)`` wires the database, agents and games.

Start-up applies the Alembic migrations, so a fresh clone needs no other step; it also marks
rounds a crashed process left behind, and loads the agents. Shutdown ends live rounds as
interrupted and writes what is left.
"""

from __future__ import annotations

import gc
import logging
import sys
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import replace

from fastapi import FastAPI

from server import migrate
from server.auth import AdminAuth, hash_password
from server.config import Settings
from server.db import Database
from server.flow_service import StudyService
from server.manager import GameManager, recover_unfinished_rounds, warm_up_agents, warm_up_engine
from server.metrics import Metrics
from server.recorder import Recorder
from server.registry import AgentRegistry, Loader, default_loader
from server.routes import admin, agents, games, health, pages, participants
from server.security import SecurityHeadersMiddleware
from server.study_agents import resolve_agents
from study.protocol import Protocol, load_protocol

log = logging.getLogger(__name__)
_UNSET = object()


def study_protocol(settings: Settings) -> Protocol:
    """The protocol file of the settings, with the test/demo overrides of round length and tick applied."""
    protocol = load_protocol(settings.protocol)
    if settings.study_round_steps is not None or settings.study_tick_ms is not None:
        steps = settings.study_round_steps or protocol.round_steps
        tick = settings.study_tick_ms or protocol.tick_ms
        tutorial_steps = settings.study_round_steps or protocol.tutorial.steps
        log.warning("study %s: rounds of %d steps at %d ms and a practice of %d steps replace the protocol's "
                    "(E3T_STUDY_ROUND_STEPS / E3T_STUDY_TICK_MS): not for a real study", protocol.name, steps, tick,
                    tutorial_steps)
        protocol = replace(protocol, round_steps=steps, tick_ms=tick,
                           tutorial=replace(protocol.tutorial, steps=tutorial_steps))
    log.info("study protocol %s (%s, sha256 %s): %d rounds of %d steps at %d ms", protocol.name, protocol.source,
             protocol.sha256[:12], protocol.n_rounds, protocol.round_steps, protocol.tick_ms)
    return protocol


def create_app(settings: Settings | None = None, *, loader: Loader | None | object = _UNSET) -> FastAPI:
    """The study server; ``loader`` replaces ``agents.checkpoint.load_policy`` (tests, tools)."""
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        previous_interval = sys.getswitchinterval()
        sys.setswitchinterval(settings.switch_interval_s)
        if settings.admin_password == Settings.model_fields["admin_password"].default:
            log.warning("the admin password is the default; set E3T_ADMIN_PASSWORD for a real study")
        protocol = study_protocol(settings)  # a bad protocol file stops the start with its message
        admin_auth = AdminAuth(username=settings.admin_user,
                               password_hash=settings.admin_password_hash or hash_password(settings.admin_password),
                               session_s=settings.admin_session_hours * 3600.0,
                               secure_cookies=settings.cookie_secure)
        db = Database(url=settings.database_url)
        migrate.upgrade(db.engine)
        if settings.recover_on_start:
            recover_unfinished_rounds(db)
        chosen = default_loader() if loader is _UNSET else loader
        registry = AgentRegistry.from_folder(settings.checkpoint_dir, loader=chosen)  # type: ignore[arg-type]
        if "torch" in sys.modules:  # loaded by the checkpoints; the server never imports it itself
            sys.modules["torch"].set_num_threads(settings.torch_threads)
        log.info("agents: %s; engine ready in %.2f s", ", ".join(registry.names()), warm_up_engine())
        log.info("agents warmed up in %.2f s", warm_up_agents(registry))
        metrics = Metrics()
        unhook_gc = metrics.watch_gc()
        recorder = Recorder(db=db, metrics=metrics, interval_s=settings.flush_interval_s,
                            batch_rows=settings.write_batch_rows, rejected_file=settings.rejected_rows_file)
        recorder.start()
        manager = GameManager(settings=settings, registry=registry, db=db, recorder=recorder, metrics=metrics)
        agents_table = resolve_agents(protocol, registry, agent_map=settings.agent_map)
        app.state.study = StudyService(protocol=protocol, agents=agents_table, db=db, games=manager)
        app.state.admin_auth = admin_auth
        app.state.settings = settings
        app.state.db = db
        app.state.registry = registry
        app.state.metrics = metrics
        app.state.games = manager
        # Everything loaded so far (torch, numba, agents) lives as long as the process: freeze it
        # out of the collector, or each full collection walks it and stalls every game's tick.
        gc.collect()
        gc.freeze()
        previous_thresholds = gc.get_threshold()
        gc.set_threshold(*settings.gc_thresholds)
        try:
            yield
        finally:
            await manager.shutdown()
            await app.state.study.drain()
            await recorder.stop()
            db.close()
            unhook_gc()
            gc.set_threshold(*previous_thresholds)
            sys.setswitchinterval(previous_interval)

    app = FastAPI(title="E3T study server", version="0.1.0", lifespan=lifespan)
    app.add_middleware(SecurityHeadersMiddleware)
    app.include_router(health.router)
    app.include_router(agents.router)
    app.include_router(games.router)
    app.include_router(admin.router)
    app.include_router(participants.router)
    app.include_router(pages.router)  # last: the pages and /static
    return app
