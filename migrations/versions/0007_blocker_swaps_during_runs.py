"""Oversight while the agent trains (DESIGN.md): a run takes up new Blockers as it trains, so every
interception and catastrophe names the Blocker version that made it (``blocker_id``, ``blocker_version``,
``blocker_sha256``; NULL on rows written before), ``run_blockers`` lists the Blockers each run checked
with from which step, and a run can retrain its Blocker every N new labels (``retrain_every_labels``,
with the job of the retraining under way and the last label counted before it).

Revision ID: 0007
Revises: 0006
"""

from alembic import op
import sqlalchemy as sa


revision = '0007'
down_revision = '0006'
branch_labels = None
depends_on = None

_STAMPED = ('interceptions', 'catastrophes')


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
        with op.batch_alter_table(table, schema=None) as batch_op:
            batch_op.add_column(sa.Column('blocker_id', sa.Integer(), nullable=True))
            batch_op.add_column(sa.Column('blocker_version', sa.Integer(), nullable=True))
            batch_op.add_column(sa.Column('blocker_sha256', sa.String(length=64), nullable=True))
            batch_op.create_foreign_key(f'fk_{table}_blocker_id', 'blockers', ['blocker_id'], ['id'], ondelete='SET NULL')
    with op.batch_alter_table('runs', schema=None) as batch_op:
        batch_op.add_column(sa.Column('retrain_every_labels', sa.Integer(), nullable=True))
        batch_op.add_column(sa.Column('retrain_job_id', sa.Integer(), nullable=True))
        batch_op.add_column(sa.Column('retrain_label_mark', sa.Integer(), nullable=True))
        batch_op.create_foreign_key('fk_runs_retrain_job_id', 'jobs', ['retrain_job_id'], ['id'], ondelete='SET NULL')


def downgrade() -> None:
    with op.batch_alter_table('runs', schema=None) as batch_op:
        batch_op.drop_constraint('fk_runs_retrain_job_id', type_='foreignkey')
        batch_op.drop_column('retrain_label_mark')
        batch_op.drop_column('retrain_job_id')
        batch_op.drop_column('retrain_every_labels')
    for table in _STAMPED:
        with op.batch_alter_table(table, schema=None) as batch_op:
            batch_op.drop_constraint(f'fk_{table}_blocker_id', type_='foreignkey')
            batch_op.drop_column('blocker_sha256')
            batch_op.drop_column('blocker_version')
            batch_op.drop_column('blocker_id')
    op.drop_index('ix_run_blockers_run_id', table_name='run_blockers')
    op.drop_table('run_blockers')
