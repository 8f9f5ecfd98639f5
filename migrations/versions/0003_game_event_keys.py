"""Game events get a key the server draws, unique: a write retried after a commit whose answer was lost
(the connection dropped) must not store its events twice. Rows from before have none.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-18
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    # Batch mode: SQLite cannot add constraints in place, so the table is recreated there.
    with op.batch_alter_table("game_events") as batch:
        batch.add_column(sa.Column("event_key", sa.String(length=32), nullable=True))
        batch.create_unique_constraint("uq_game_events_event_key", ["event_key"])


def downgrade() -> None:
    with op.batch_alter_table("game_events") as batch:
        batch.drop_constraint("uq_game_events_event_key", type_="unique")
        batch.drop_column("event_key")
