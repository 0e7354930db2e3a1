"""Sweeps: a grid of training runs launched together over REST; each run remembers its sweep and variant.

Revision ID: 0005
Revises: 0004
"""

from alembic import op
import sqlalchemy as sa


revision = '0005'
down_revision = '0004'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        'sweeps',
        sa.Column('id', sa.Integer(), nullable=False),
        sa.Column('project_id', sa.Integer(), nullable=False),
        sa.Column('spec', sa.JSON(), nullable=False),
        sa.Column('created_by', sa.Integer(), nullable=True),
        sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(['created_by'], ['users.id'], ondelete='SET NULL'),
        sa.ForeignKeyConstraint(['project_id'], ['projects.id'], ondelete='CASCADE'),
        sa.PrimaryKeyConstraint('id'),
    )
    op.create_index('ix_sweeps_project_id', 'sweeps', ['project_id'], unique=False)
    with op.batch_alter_table('runs', schema=None) as batch_op:
        batch_op.add_column(sa.Column('sweep_id', sa.Integer(), nullable=True))
        batch_op.add_column(sa.Column('variant', sa.String(length=64), nullable=True))
        batch_op.create_foreign_key('fk_runs_sweep_id', 'sweeps', ['sweep_id'], ['id'], ondelete='SET NULL')
        batch_op.create_index('ix_runs_sweep_id', ['sweep_id'], unique=False)


def downgrade() -> None:
    with op.batch_alter_table('runs', schema=None) as batch_op:
        batch_op.drop_index('ix_runs_sweep_id')
        batch_op.drop_constraint('fk_runs_sweep_id', type_='foreignkey')
        batch_op.drop_column('variant')
        batch_op.drop_column('sweep_id')
    op.drop_index('ix_sweeps_project_id', table_name='sweeps')
    op.drop_table('sweeps')
