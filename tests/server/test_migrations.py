"""The Alembic migrations build the models' schema from empty and tear it down again."""

from __future__ import annotations

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import inspect, text

from server import migrate
from server.db import make_engine
from server.models import Base

TABLES = {"participants", "rounds", "steps", "game_events", "participant_events", "questionnaire_answers"}
HEAD = "0003"


def _upgrade_then_downgrade(url: str) -> None:
    engine = make_engine(url)
    try:
        migrate.upgrade(engine)
        assert set(inspect(engine).get_table_names()) >= TABLES
        with engine.connect() as conn:
            diff = compare_metadata(MigrationContext.configure(conn, opts={"compare_type": True}), Base.metadata)
            assert diff == [], f"models and migrations disagree: {diff}"
            assert conn.execute(text("select version_num from alembic_version")).scalar() == HEAD
        migrate.upgrade(engine)  # a second upgrade (a restart) is a no-op
        migrate.downgrade(engine)
        assert not TABLES & set(inspect(engine).get_table_names())
        migrate.upgrade(engine)  # and up again from base
        assert set(inspect(engine).get_table_names()) >= TABLES
    finally:
        engine.dispose()


def test_migrations_upgrade_an_empty_sqlite_database_and_downgrade_it_again(sqlite_url):
    _upgrade_then_downgrade(sqlite_url)


@pytest.mark.postgres
def test_migrations_upgrade_an_empty_postgres_database_and_downgrade_it_again(postgres_url):
    _upgrade_then_downgrade(postgres_url)


def test_sqlite_databases_are_opened_in_wal_mode(sqlite_url):
    engine = make_engine(sqlite_url)
    try:
        with engine.connect() as conn:
            assert conn.execute(text("PRAGMA journal_mode")).scalar() == "wal"
    finally:
        engine.dispose()


def _events_keep_across_0003(url: str) -> None:
    engine = make_engine(url)
    try:
        migrate.upgrade(engine, revision="0002")
        with engine.begin() as conn:
            for kind in ("connected", "disconnected"):  # events stored before keys existed
                conn.execute(text("insert into game_events (kind, server_time, detail) values (:k, 1.0, '{}')"),
                             {"k": kind})
        migrate.upgrade(engine)
        with engine.begin() as conn:
            assert conn.execute(text("select kind, event_key from game_events order by id")).all() == [
                ("connected", None), ("disconnected", None)]  # several rows without a key are fine
            conn.execute(text("insert into game_events (kind, server_time, detail, event_key) "
                              "values ('connected', 2.0, '{}', 'k1')"))
        with pytest.raises(Exception), engine.begin() as conn:  # noqa: B017 - IntegrityError of either driver
            conn.execute(text("insert into game_events (kind, server_time, detail, event_key) "
                              "values ('connected', 3.0, '{}', 'k1')"))
        migrate.downgrade(engine, revision="0002")
        with engine.connect() as conn:
            assert conn.execute(text("select count(*) from game_events")).scalar() == 3
        assert "event_key" not in {c["name"] for c in inspect(engine).get_columns("game_events")}
    finally:
        engine.dispose()


def test_migration_0003_keeps_the_events_stored_before_it_on_sqlite(sqlite_url):
    _events_keep_across_0003(sqlite_url)


@pytest.mark.postgres
def test_migration_0003_keeps_the_events_stored_before_it_on_postgres(postgres_url):
    _events_keep_across_0003(postgres_url)
