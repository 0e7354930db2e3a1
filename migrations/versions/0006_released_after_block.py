"""A new cause of catastrophe, ``released_after_block`` (core.safety.attribution): of the catastrophes a
check in the window blocked, those where a later step of the window executed the policy's action again.
Rows written before it say ``blocked_not_saved`` for both kinds; their windows (in ``record``) tell them
apart, so the upgrade re-attributes them and the downgrade merges them back. The schema is unchanged:
in offline mode (``--sql``) there are no rows to read, and nothing is written.

Revision ID: 0006
Revises: 0005
"""

from alembic import context, op
import sqlalchemy as sa


revision = '0006'
down_revision = '0005'
branch_labels = None
depends_on = None

_catastrophes = sa.table(
    'catastrophes', sa.column('id', sa.Integer()), sa.column('cause', sa.String(32)), sa.column('record', sa.JSON()),
)


def _released(window: list[dict]) -> bool:
    """A step of the window blocked and a later one did not (core.safety.attribution.attribute)."""
    blocked = [bool(step.get('blocked')) for step in window]
    return True in blocked and not all(blocked[blocked.index(True) + 1:])


def _recause(old: str, new: str, moves) -> None:
    """Give the rows of cause ``old`` whose record ``moves(record)`` selects the cause ``new``."""
    if context.is_offline_mode():
        return
    connection = op.get_bind()
    rows = connection.execute(sa.select(_catastrophes.c.id, _catastrophes.c.record).where(_catastrophes.c.cause == old))
    for row_id, record in rows.fetchall():
        if not moves(record):
            continue
        connection.execute(
            _catastrophes.update().where(_catastrophes.c.id == row_id).values(cause=new, record={**record, 'cause': new})
        )


def upgrade() -> None:
    _recause('blocked_not_saved', 'released_after_block', moves=lambda record: _released(record.get('window', [])))


def downgrade() -> None:
    _recause('released_after_block', 'blocked_not_saved', moves=lambda record: True)
