"""policies: the policy registry and policy evaluations

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-17 22:00:00.000000

"""

from alembic import op
import sqlalchemy as sa
import backend.db


revision = '0008'
down_revision = '0007'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('policy',
    sa.Column('id', sa.String(length=36), nullable=False),
    sa.Column('name', sa.String(length=128), nullable=False),
    sa.Column('task_id', sa.Integer(), nullable=False),
    sa.Column('head', sa.String(length=16), nullable=False),
    sa.Column('objective', sa.String(length=32), nullable=False),
    sa.Column('dataset_id', sa.String(length=36), nullable=True),
    sa.Column('reward_artifact_id', sa.String(length=36), nullable=True),
    sa.Column('job_id', sa.String(length=36), nullable=True),
    sa.Column('config', sa.JSON(), nullable=False),
    sa.Column('code_version', sa.String(length=64), nullable=False),
    sa.Column('metrics', sa.JSON(), nullable=False),
    sa.Column('checkpoint_path', sa.String(length=512), nullable=False),
    sa.Column('status', sa.String(length=16), nullable=False),
    sa.Column('created_by', sa.Integer(), nullable=True),
    sa.Column('created_at', backend.db.UTCDateTime(timezone=True), nullable=False),
    sa.Column('retired_at', backend.db.UTCDateTime(timezone=True), nullable=True),
    sa.ForeignKeyConstraint(['created_by'], ['user.id'], name=op.f('fk_policy_created_by_user'), ondelete='SET NULL'),
    sa.ForeignKeyConstraint(['dataset_id'], ['dataset.id'], name=op.f('fk_policy_dataset_id_dataset'), ondelete='SET NULL'),
    sa.ForeignKeyConstraint(['job_id'], ['job.id'], name=op.f('fk_policy_job_id_job')),
    sa.ForeignKeyConstraint(['reward_artifact_id'], ['reward_artifact.id'], name=op.f('fk_policy_reward_artifact_id_reward_artifact'), ondelete='SET NULL'),
    sa.ForeignKeyConstraint(['task_id'], ['task.id'], name=op.f('fk_policy_task_id_task')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_policy')),
    sa.UniqueConstraint('job_id', name=op.f('uq_policy_job_id'))
    )
    with op.batch_alter_table('policy', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_policy_created_at'), ['created_at'], unique=False)
        batch_op.create_index(batch_op.f('ix_policy_dataset_id'), ['dataset_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_policy_status'), ['status'], unique=False)
        batch_op.create_index(batch_op.f('ix_policy_task_id'), ['task_id'], unique=False)

    op.create_table('policy_evaluation',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('policy_id', sa.String(length=36), nullable=False),
    sa.Column('job_id', sa.String(length=36), nullable=True),
    sa.Column('task', sa.String(length=64), nullable=False),
    sa.Column('episodes', sa.Integer(), nullable=False),
    sa.Column('successes', sa.Integer(), nullable=False),
    sa.Column('success_rate', sa.Float(), nullable=False),
    sa.Column('ci_low', sa.Float(), nullable=False),
    sa.Column('ci_high', sa.Float(), nullable=False),
    sa.Column('median_success_s', sa.Float(), nullable=True),
    sa.Column('subtask_rates', sa.JSON(), nullable=False),
    sa.Column('per_seed', sa.JSON(), nullable=False),
    sa.Column('created_at', backend.db.UTCDateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['job_id'], ['job.id'], name=op.f('fk_policy_evaluation_job_id_job')),
    sa.ForeignKeyConstraint(['policy_id'], ['policy.id'], name=op.f('fk_policy_evaluation_policy_id_policy'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_policy_evaluation')),
    sa.UniqueConstraint('job_id', name=op.f('uq_policy_evaluation_job_id'))
    )
    with op.batch_alter_table('policy_evaluation', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_policy_evaluation_created_at'), ['created_at'], unique=False)
        batch_op.create_index(batch_op.f('ix_policy_evaluation_policy_id'), ['policy_id'], unique=False)


def downgrade() -> None:
    with op.batch_alter_table('policy_evaluation', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_policy_evaluation_policy_id'))
        batch_op.drop_index(batch_op.f('ix_policy_evaluation_created_at'))

    op.drop_table('policy_evaluation')
    with op.batch_alter_table('policy', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_policy_task_id'))
        batch_op.drop_index(batch_op.f('ix_policy_status'))
        batch_op.drop_index(batch_op.f('ix_policy_dataset_id'))
        batch_op.drop_index(batch_op.f('ix_policy_created_at'))

    op.drop_table('policy')
