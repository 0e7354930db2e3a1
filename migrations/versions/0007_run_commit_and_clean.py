"""A run's commit and whether its tree was clean (``core.learning.code_state``), as their own columns
beside the ``code_version`` string. Rows written before are filled from that string: ``0.1.0+89879b5+dirty``
is commit ``89879b5`` on a modified tree, ``0.1.0`` alone an unknown commit (not clean). In offline mode
(``--sql``) there are no rows to read, and only the schema changes.

Revision ID: 0007
Revises: 0006
"""

from alembic import context, op
import sqlalchemy as sa


revision = '0007'
down_revision = '0006'
branch_labels = None
depends_on = None

_runs = sa.table('runs', sa.column('id', sa.Integer()), sa.column('code_version', sa.String(64)),
                 sa.column('commit', sa.String(40)), sa.column('clean', sa.Boolean()))


def _parsed(version: str | None) -> tuple[str | None, bool]:
    """(commit, clean) of a code_version string (core.learning.code_state.parse_code_version, kept here
    as the migration ran it)."""
    parts = (version or '').split('+')
    commits = [part for part in parts[1:] if part != 'dirty']
    commit = commits[0] if commits else None
    return commit, commit is not None and parts[-1] != 'dirty'


def upgrade() -> None:
    # In place, not through a batch copy of the table: on SQLite a rebuilt ``runs`` would cascade-delete
    # every row that references a run.
    op.add_column('runs', sa.Column('commit', sa.String(length=40), nullable=True))
    op.add_column('runs', sa.Column('clean', sa.Boolean(), nullable=True))
    if context.is_offline_mode():
        return
    connection = op.get_bind()
    for row_id, version in connection.execute(sa.select(_runs.c.id, _runs.c.code_version)).fetchall():
        commit, clean = _parsed(version)
        connection.execute(_runs.update().where(_runs.c.id == row_id).values(commit=commit, clean=clean))


def downgrade() -> None:
    op.drop_column('runs', 'clean')
    op.drop_column('runs', 'commit')
