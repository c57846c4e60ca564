"""supervision: needs-help alarms and interventions

Revision ID: 0010
Revises: 0009
Create Date: 2026-12-18 00:00:00.000000
"""

from alembic import op
import sqlalchemy as sa
import backend.db


revision = '0010'
down_revision = '0009'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('alarm',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('robot_id', sa.String(length=32), nullable=False),
    sa.Column('episode_id', sa.String(length=36), nullable=False),
    sa.Column('reason', sa.String(length=32), nullable=False),
    sa.Column('detail', sa.JSON(), nullable=False),
    sa.Column('urgency', sa.Float(), nullable=False),
    sa.Column('t_s', sa.Float(), nullable=False),
    sa.Column('raised_at', backend.db.UTCDateTime(timezone=True), nullable=False),
    sa.Column('resolved_at', backend.db.UTCDateTime(timezone=True), nullable=True),
    sa.Column('resolved_by', sa.Integer(), nullable=True),
    sa.Column('resolution', sa.String(length=32), nullable=True),
    sa.ForeignKeyConstraint(['resolved_by'], ['user.id'], name=op.f('fk_alarm_resolved_by_user'), ondelete='SET NULL'),
    sa.ForeignKeyConstraint(['robot_id'], ['robot.id'], name=op.f('fk_alarm_robot_id_robot')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_alarm')),
    sa.UniqueConstraint('episode_id', 'reason', name=op.f('uq_alarm_episode_id'))
    )
    with op.batch_alter_table('alarm', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_alarm_episode_id'), ['episode_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_alarm_raised_at'), ['raised_at'], unique=False)
        batch_op.create_index(batch_op.f('ix_alarm_resolved_at'), ['resolved_at'], unique=False)
        batch_op.create_index(batch_op.f('ix_alarm_robot_id'), ['robot_id'], unique=False)

    op.create_table('intervention',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('episode_id', sa.String(length=36), nullable=False),
    sa.Column('robot_id', sa.String(length=32), nullable=False),
    sa.Column('supervisor_id', sa.Integer(), nullable=True),
    sa.Column('session_id', sa.String(length=36), nullable=False),
    sa.Column('alarm_id', sa.Integer(), nullable=True),
    sa.Column('reason', sa.String(length=200), nullable=False),
    sa.Column('started_at', backend.db.UTCDateTime(timezone=True), nullable=False),
    sa.Column('ended_at', backend.db.UTCDateTime(timezone=True), nullable=True),
    sa.Column('start_t_s', sa.Float(), nullable=True),
    sa.Column('end_t_s', sa.Float(), nullable=True),
    sa.Column('action', sa.String(length=16), nullable=True),
    sa.ForeignKeyConstraint(['alarm_id'], ['alarm.id'], name=op.f('fk_intervention_alarm_id_alarm'), ondelete='SET NULL'),
    sa.ForeignKeyConstraint(['robot_id'], ['robot.id'], name=op.f('fk_intervention_robot_id_robot')),
    sa.ForeignKeyConstraint(['supervisor_id'], ['user.id'], name=op.f('fk_intervention_supervisor_id_user'), ondelete='SET NULL'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_intervention')),
    sa.UniqueConstraint('session_id', name=op.f('uq_intervention_session_id'))
    )
    with op.batch_alter_table('intervention', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_intervention_episode_id'), ['episode_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_intervention_robot_id'), ['robot_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_intervention_started_at'), ['started_at'], unique=False)
        batch_op.create_index(batch_op.f('ix_intervention_supervisor_id'), ['supervisor_id'], unique=False)



def downgrade() -> None:
    with op.batch_alter_table('intervention', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_intervention_supervisor_id'))
        batch_op.drop_index(batch_op.f('ix_intervention_started_at'))
        batch_op.drop_index(batch_op.f('ix_intervention_robot_id'))
        batch_op.drop_index(batch_op.f('ix_intervention_episode_id'))

    op.drop_table('intervention')
    with op.batch_alter_table('alarm', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_alarm_robot_id'))
        batch_op.drop_index(batch_op.f('ix_alarm_resolved_at'))
        batch_op.drop_index(batch_op.f('ix_alarm_raised_at'))
        batch_op.drop_index(batch_op.f('ix_alarm_episode_id'))

    op.drop_table('alarm')
