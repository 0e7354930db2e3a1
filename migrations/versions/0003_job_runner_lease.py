"""Jobs name the runner that claimed them and the host their worker runs on, so that several server
processes (on one machine or several) share one database: each queued job is claimed by exactly one
runner, and a running job whose worker is gone (a dead pid on its host, or a heartbeat older than the
lease) is marked interrupted, to be resumed.

Revision ID: 0003
Revises: 0002
"""

from alembic import op
import sqlalchemy as sa


revision = '0003'
down_revision = '0002'
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table('jobs', schema=None) as batch_op:
        batch_op.add_column(sa.Column('runner', sa.String(length=64), nullable=True))
        batch_op.add_column(sa.Column('host', sa.String(length=255), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table('jobs', schema=None) as batch_op:
        batch_op.drop_column('host')
        batch_op.drop_column('runner')
