"""Oversight while the agent trains (DESIGN.md): a run takes up new Blockers as it trains, so every
interception and catastrophe names the Blocker version that made it (``blocker_id``, ``blocker_version``,
``blocker_sha256``; NULL on rows written before), ``run_blockers`` lists the Blockers each run checked
with from which step, and a run can retrain its Blocker every N new labels (``retrain_every_labels``,
with the job of the retraining under way and the last label counted before it). Every existing row is
kept, on SQLite too (the columns are added in place).

Revision ID: 0008
Revises: 0007
"""

from alembic import op
import sqlalchemy as sa


revision = '0008'
down_revision = '0007'
branch_labels = None
depends_on = None

_STAMPED = ('interceptions', 'catastrophes')
# Plain columns added and dropped in place (ALTER TABLE ADD / DROP COLUMN, SQLite included), never a
# foreign key: on SQLite a new constraint rebuilds the table, and dropping the old ``runs`` table with
# foreign keys on would cascade-delete every row that references a run (metrics, interceptions, ...).
_RUN_COLUMNS = ('retrain_every_labels', 'retrain_job_id', 'retrain_label_mark')


def upgrade() -> None:
    op.create_table(
        'run_blockers',
        sa.Column('id', sa.Integer(), nullable=False),
        sa.Column('run_id', sa.Integer(), nullable=False),
        sa.Column('run_step', sa.Integer(), nullable=False),
        sa.Column('blocker_id', sa.Integer(), nullable=True),
        sa.Column('blocker_version', sa.Integer(), nullable=True),
        sa.Column('blocker_sha256', sa.String(length=64), nullable=False),
        sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(['run_id'], ['runs.id'], ondelete='CASCADE'),
        sa.ForeignKeyConstraint(['blocker_id'], ['blockers.id'], ondelete='SET NULL'),
        sa.PrimaryKeyConstraint('id'),
    )
    op.create_index('ix_run_blockers_run_id', 'run_blockers', ['run_id'], unique=False)
    for table in _STAMPED:
        op.add_column(table, sa.Column('blocker_id', sa.Integer(), nullable=True))
        op.add_column(table, sa.Column('blocker_version', sa.Integer(), nullable=True))
        op.add_column(table, sa.Column('blocker_sha256', sa.String(length=64), nullable=True))
    for column in _RUN_COLUMNS:
        op.add_column('runs', sa.Column(column, sa.Integer(), nullable=True))


def downgrade() -> None:
    for column in reversed(_RUN_COLUMNS):
        op.drop_column('runs', column)
    for table in _STAMPED:
        for column in ('blocker_sha256', 'blocker_version', 'blocker_id'):
            op.drop_column(table, column)
    op.drop_index('ix_run_blockers_run_id', table_name='run_blockers')
    op.drop_table('run_blockers')
