"""Consistent snapshots of the study database while the server runs, and their restore.

SQLite: the online backup API copies a consistent snapshot page by page without stopping
writers (WAL mode lets the game loop keep writing meanwhile). PostgreSQL: ``pg_dump`` in its
custom format (a consistent snapshot by MVCC), restored with ``pg_restore``. A restore never
overwrites an existing database file or a non-empty PostgreSQL database: restore into a fresh
target, then point ``E3T_DATABASE_URL`` at it.
"""

from __future__ import annotations

import shutil
import sqlite3
import subprocess
from pathlib import Path

from sqlalchemy.engine import make_url


class BackupError(RuntimeError):
    """A backup or restore that could not be done, and why."""


def _sqlite_path(url: str) -> Path:
    parsed = make_url(url)
    if not parsed.database or parsed.database == ":memory:":
        raise BackupError(f"{url}: an in-memory SQLite database has nothing to back up")
    return Path(parsed.database)


def _libpq_url(url: str) -> str:
    """The URL as pg_dump/psql take it (no SQLAlchemy driver suffix)."""
    return make_url(url).set(drivername="postgresql").render_as_string(hide_password=False)


def backup(database_url: str, out: Path) -> Path:
    """Write a consistent snapshot of the database to ``out`` (refuses to overwrite it)."""
    out = Path(out)
    if out.exists():
        raise BackupError(f"{out} exists; choose a new file for the backup")
    out.parent.mkdir(parents=True, exist_ok=True)
    backend = make_url(database_url).get_backend_name()
    if backend == "sqlite":
        source = _sqlite_path(database_url)
        if not source.is_file():
            raise BackupError(f"{source}: no such database file")
        tmp = out.with_name(out.name + ".partial")
        src = sqlite3.connect(f"file:{source}?mode=ro", uri=True)
        dst = sqlite3.connect(tmp)
        try:
            src.backup(dst, pages=1024)  # in steps, so writers are never held up for long
        finally:
            dst.close()
            src.close()
        tmp.replace(out)
        return out
    if backend == "postgresql":
        try:
            _run_pg_tool("pg_dump", "--format=custom", "--no-owner", f"--file={out}", _libpq_url(database_url))
        except BackupError:
            out.unlink(missing_ok=True)
            raise
        return out
    raise BackupError(f"backups of {backend} databases are not supported (SQLite and PostgreSQL are)")


def _run_pg_tool(tool: str, *args: str) -> None:
    """Run pg_dump or pg_restore; BackupError with its message when it is missing or fails."""
    if shutil.which(tool) is None:
        raise BackupError(f"{tool} is not installed (Debian: postgresql-client)")
    result = subprocess.run([tool, *args], capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise BackupError(f"{tool} failed: {result.stderr.strip()}")


def restore(backup_file: Path, database_url: str) -> None:
    """Load a backup into a new SQLite file or an empty PostgreSQL database."""
    backup_file = Path(backup_file)
    if not backup_file.is_file():
        raise BackupError(f"{backup_file}: no such backup")
    backend = make_url(database_url).get_backend_name()
    if backend == "sqlite":
        target = _sqlite_path(database_url)
        if target.exists():
            raise BackupError(f"{target} exists; restore into a new file")
        src = sqlite3.connect(f"file:{backup_file}?mode=ro", uri=True)
        try:
            if src.execute("PRAGMA integrity_check").fetchone()[0] != "ok":
                raise BackupError(f"{backup_file}: not an intact SQLite database")
            dst = sqlite3.connect(target)
            try:
                src.backup(dst)
            finally:
                dst.close()
        except sqlite3.DatabaseError as exc:
            target.unlink(missing_ok=True)
            raise BackupError(f"{backup_file}: not a SQLite backup ({exc})") from exc
        finally:
            src.close()
        return
    if backend == "postgresql":
        _run_pg_tool("pg_restore", "--no-owner", "--exit-on-error", f"--dbname={_libpq_url(database_url)}",
                     str(backup_file))
        return
    raise BackupError(f"restores into {backend} databases are not supported (SQLite and PostgreSQL are)")
