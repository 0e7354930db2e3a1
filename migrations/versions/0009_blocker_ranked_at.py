"""The labelling queue ranks by the newest Blocker that has scored every transition (``blockers.ranked_at``,
when its re-rank finished), so that a new Blocker's scoring, chunk by chunk, never leaves the queue half
ranked (``server.services.scores``). The Blockers stored before had been ranked as soon as they were
registered: each is marked ranked at its ``created_at``, which keeps the queue ranking by the newest. The
column is added in place (SQLite included): every row is kept.

Revision ID: 0009
Revises: 0008
"""

from alembic import op
import sqlalchemy as sa


revision = '0009'
down_revision = '0008'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column('blockers', sa.Column('ranked_at', sa.DateTime(timezone=True), nullable=True))
    op.execute(sa.text('UPDATE blockers SET ranked_at = created_at'))


def downgrade() -> None:
    op.drop_column('blockers', 'ranked_at')
