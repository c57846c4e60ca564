"""queue teleop markers

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-14 19:02:20.825580
"""

from alembic import op
import sqlalchemy as sa
import backend.db


revision = '0003'
down_revision = '0002'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('queue_entry',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('user_id', sa.Integer(), nullable=False),
    sa.Column('tasks', sa.JSON(), nullable=False),
    sa.Column('status', sa.String(length=16), nullable=False),
    sa.Column('created_at', backend.db.UTCDateTime(timezone=True), nullable=False),
    sa.Column('assigned_at', backend.db.UTCDateTime(timezone=True), nullable=True),
    sa.Column('ended_at', backend.db.UTCDateTime(timezone=True), nullable=True),
    sa.Column('disconnected_at', backend.db.UTCDateTime(timezone=True), nullable=True),
    sa.Column('session_id', sa.String(length=36), nullable=True),
    sa.ForeignKeyConstraint(['user_id'], ['user.id'], name=op.f('fk_queue_entry_user_id_user'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_queue_entry'))
    )
    with op.batch_alter_table('queue_entry', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_queue_entry_status'), ['status'], unique=False)
        batch_op.create_index(batch_op.f('ix_queue_entry_user_id'), ['user_id'], unique=False)

    op.create_table('teleop_session',
    sa.Column('id', sa.String(length=36), nullable=False),
    sa.Column('user_id', sa.Integer(), nullable=False),
    sa.Column('robot_id', sa.String(length=32), nullable=False),
    sa.Column('task_id', sa.Integer(), nullable=False),
    sa.Column('status', sa.String(length=16), nullable=False),
    sa.Column('started_at', backend.db.UTCDateTime(timezone=True), nullable=False),
    sa.Column('ended_at', backend.db.UTCDateTime(timezone=True), nullable=True),
    sa.Column('end_reason', sa.String(length=64), nullable=True),
    sa.Column('episodes', sa.Integer(), nullable=False),
    sa.ForeignKeyConstraint(['robot_id'], ['robot.id'], name=op.f('fk_teleop_session_robot_id_robot')),
    sa.ForeignKeyConstraint(['task_id'], ['task.id'], name=op.f('fk_teleop_session_task_id_task')),
    sa.ForeignKeyConstraint(['user_id'], ['user.id'], name=op.f('fk_teleop_session_user_id_user'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_teleop_session'))
    )
    with op.batch_alter_table('teleop_session', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_teleop_session_robot_id'), ['robot_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_teleop_session_status'), ['status'], unique=False)
        batch_op.create_index(batch_op.f('ix_teleop_session_user_id'), ['user_id'], unique=False)

    op.create_table('subtask_marker',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('episode_id', sa.String(length=36), nullable=False),
    sa.Column('name', sa.String(length=64), nullable=True),
    sa.Column('index', sa.Integer(), nullable=False),
    sa.Column('t_s', sa.Float(), nullable=False),
    sa.Column('source', sa.String(length=16), nullable=False),
    sa.ForeignKeyConstraint(['episode_id'], ['episode.id'], name=op.f('fk_subtask_marker_episode_id_episode'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_subtask_marker'))
    )
    with op.batch_alter_table('subtask_marker', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_subtask_marker_episode_id'), ['episode_id'], unique=False)

    with op.batch_alter_table('episode', schema=None) as batch_op:
        batch_op.add_column(sa.Column('trim_start_s', sa.Float(), nullable=True))
        batch_op.add_column(sa.Column('trim_end_s', sa.Float(), nullable=True))
        batch_op.add_column(sa.Column('session_id', sa.String(length=36), nullable=True))
        batch_op.create_index(batch_op.f('ix_episode_session_id'), ['session_id'], unique=False)



def downgrade() -> None:
    with op.batch_alter_table('episode', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_episode_session_id'))
        batch_op.drop_column('session_id')
        batch_op.drop_column('trim_end_s')
        batch_op.drop_column('trim_start_s')

    with op.batch_alter_table('subtask_marker', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_subtask_marker_episode_id'))

    op.drop_table('subtask_marker')
    with op.batch_alter_table('teleop_session', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_teleop_session_user_id'))
        batch_op.drop_index(batch_op.f('ix_teleop_session_status'))
        batch_op.drop_index(batch_op.f('ix_teleop_session_robot_id'))

    op.drop_table('teleop_session')
    with op.batch_alter_table('queue_entry', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_queue_entry_user_id'))
        batch_op.drop_index(batch_op.f('ix_queue_entry_status'))

    op.drop_table('queue_entry')
