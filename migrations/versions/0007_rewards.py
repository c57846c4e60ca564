"""rewards: episode ratings, versioned fusion weights, episode rewards, reward artifacts

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-17 21:05:59.443324

Every task present gets version 1 of its fusion weights, the unit weights (a task added
later has them implicitly until an admin writes a version).
"""

import datetime as dt

from alembic import op
import sqlalchemy as sa
import backend.db

UNIT_WEIGHTS = {"mcq": 1.0, "comparison": 1.0, "quality": 1.0}


revision = '0007'
down_revision = '0006'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('reward_weights',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('task_id', sa.Integer(), nullable=False),
    sa.Column('version', sa.Integer(), nullable=False),
    sa.Column('weights', sa.JSON(), nullable=False),
    sa.Column('created_by', sa.Integer(), nullable=True),
    sa.Column('created_at', backend.db.UTCDateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['created_by'], ['user.id'], name=op.f('fk_reward_weights_created_by_user'), ondelete='SET NULL'),
    sa.ForeignKeyConstraint(['task_id'], ['task.id'], name=op.f('fk_reward_weights_task_id_task'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_reward_weights')),
    sa.UniqueConstraint('task_id', 'version', name='uq_reward_weights_task_id_version')
    )
    with op.batch_alter_table('reward_weights', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_reward_weights_task_id'), ['task_id'], unique=False)

    op.create_table('rating',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('task_id', sa.Integer(), nullable=False),
    sa.Column('episode_id', sa.String(length=36), nullable=False),
    sa.Column('mu', sa.Float(), nullable=False),
    sa.Column('sigma', sa.Float(), nullable=False),
    sa.Column('comparisons', sa.Integer(), nullable=False),
    sa.Column('method', sa.String(length=8), nullable=False),
    sa.Column('revision', sa.Integer(), nullable=False),
    sa.Column('updated_at', backend.db.UTCDateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['episode_id'], ['episode.id'], name=op.f('fk_rating_episode_id_episode'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['task_id'], ['task.id'], name=op.f('fk_rating_task_id_task'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_rating')),
    sa.UniqueConstraint('episode_id', name=op.f('uq_rating_episode_id'))
    )
    with op.batch_alter_table('rating', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_rating_task_id'), ['task_id'], unique=False)

    op.create_table('reward_artifact',
    sa.Column('id', sa.String(length=36), nullable=False),
    sa.Column('job_id', sa.String(length=36), nullable=False),
    sa.Column('task_id', sa.Integer(), nullable=False),
    sa.Column('dataset_id', sa.String(length=36), nullable=True),
    sa.Column('path', sa.String(length=512), nullable=False),
    sa.Column('episode_count', sa.Integer(), nullable=False),
    sa.Column('frame_count', sa.Integer(), nullable=False),
    sa.Column('weights_version', sa.Integer(), nullable=False),
    sa.Column('manifest', sa.JSON(), nullable=False),
    sa.Column('created_at', backend.db.UTCDateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['dataset_id'], ['dataset.id'], name=op.f('fk_reward_artifact_dataset_id_dataset'), ondelete='SET NULL'),
    sa.ForeignKeyConstraint(['job_id'], ['job.id'], name=op.f('fk_reward_artifact_job_id_job')),
    sa.ForeignKeyConstraint(['task_id'], ['task.id'], name=op.f('fk_reward_artifact_task_id_task')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_reward_artifact')),
    sa.UniqueConstraint('job_id', name=op.f('uq_reward_artifact_job_id'))
    )
    with op.batch_alter_table('reward_artifact', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_reward_artifact_created_at'), ['created_at'], unique=False)
        batch_op.create_index(batch_op.f('ix_reward_artifact_dataset_id'), ['dataset_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_reward_artifact_task_id'), ['task_id'], unique=False)

    op.create_table('episode_reward',
    sa.Column('episode_id', sa.String(length=36), nullable=False),
    sa.Column('task_id', sa.Integer(), nullable=False),
    sa.Column('reward', sa.Float(), nullable=True),
    sa.Column('breakdown', sa.JSON(), nullable=True),
    sa.Column('weights_version', sa.Integer(), nullable=True),
    sa.Column('snapshot_hash', sa.String(length=64), nullable=True),
    sa.Column('artifact_id', sa.String(length=36), nullable=True),
    sa.Column('computed_at', backend.db.UTCDateTime(timezone=True), nullable=True),
    sa.Column('stale', sa.Boolean(), nullable=False),
    sa.Column('revision', sa.Integer(), nullable=False),
    sa.Column('changed_at', backend.db.UTCDateTime(timezone=True), nullable=True),
    sa.ForeignKeyConstraint(['artifact_id'], ['reward_artifact.id'], name=op.f('fk_episode_reward_artifact_id_reward_artifact'), ondelete='SET NULL'),
    sa.ForeignKeyConstraint(['episode_id'], ['episode.id'], name=op.f('fk_episode_reward_episode_id_episode'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['task_id'], ['task.id'], name=op.f('fk_episode_reward_task_id_task'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('episode_id', name=op.f('pk_episode_reward'))
    )
    with op.batch_alter_table('episode_reward', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_episode_reward_artifact_id'), ['artifact_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_episode_reward_stale'), ['stale'], unique=False)
        batch_op.create_index(batch_op.f('ix_episode_reward_task_id'), ['task_id'], unique=False)

    _seed_unit_weights()


def _seed_unit_weights() -> None:
    task_ids = [row[0] for row in op.get_bind().execute(sa.text("SELECT id FROM task"))]
    weights = sa.table(
        "reward_weights",
        sa.column("task_id", sa.Integer()),
        sa.column("version", sa.Integer()),
        sa.column("weights", sa.JSON()),
        sa.column("created_at", backend.db.UTCDateTime(timezone=True)),
    )
    now = dt.datetime.now(dt.UTC)
    if task_ids:
        op.bulk_insert(
            weights,
            [{"task_id": i, "version": 1, "weights": UNIT_WEIGHTS, "created_at": now} for i in task_ids],
        )


def downgrade() -> None:
    with op.batch_alter_table('episode_reward', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_episode_reward_task_id'))
        batch_op.drop_index(batch_op.f('ix_episode_reward_stale'))
        batch_op.drop_index(batch_op.f('ix_episode_reward_artifact_id'))

    op.drop_table('episode_reward')
    with op.batch_alter_table('reward_artifact', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_reward_artifact_task_id'))
        batch_op.drop_index(batch_op.f('ix_reward_artifact_dataset_id'))
        batch_op.drop_index(batch_op.f('ix_reward_artifact_created_at'))

    op.drop_table('reward_artifact')
    with op.batch_alter_table('rating', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_rating_task_id'))

    op.drop_table('rating')
    with op.batch_alter_table('reward_weights', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_reward_weights_task_id'))

    op.drop_table('reward_weights')
