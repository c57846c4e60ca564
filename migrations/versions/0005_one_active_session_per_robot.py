"""one active teleop session per robot

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-17 18:30:00.000000
"""

from alembic import op
import sqlalchemy as sa
import backend.db


revision = '0005'
down_revision = '0004'
branch_labels = None
depends_on = None

ACTIVE = sa.text("status = 'active'")


def upgrade() -> None:
    # A database that already holds two active sessions on one robot (the race the index
    # prevents from now on) keeps the newest; the others end as the queue would end them.
    op.execute(
        """
        UPDATE teleop_session SET status = 'ended', end_reason = 'duplicate active session',
            ended_at = CURRENT_TIMESTAMP
        WHERE status = 'active' AND EXISTS (
            SELECT 1 FROM teleop_session AS newer
            WHERE newer.robot_id = teleop_session.robot_id AND newer.status = 'active'
              AND (newer.started_at > teleop_session.started_at
                   OR (newer.started_at = teleop_session.started_at
                       AND newer.id > teleop_session.id)))
        """
    )
    op.execute(
        """
        UPDATE queue_entry SET status = 'left', ended_at = CURRENT_TIMESTAMP
        WHERE status = 'assigned' AND session_id IN (
            SELECT id FROM teleop_session WHERE end_reason = 'duplicate active session')
        """
    )
    with op.batch_alter_table('teleop_session', schema=None) as batch_op:
        batch_op.create_index(
            'uq_teleop_session_active_robot',
            ['robot_id'],
            unique=True,
            sqlite_where=ACTIVE,
            postgresql_where=ACTIVE,
        )

    with op.batch_alter_table('robot', schema=None) as batch_op:
        batch_op.add_column(
            sa.Column('last_fault_at', backend.db.UTCDateTime(timezone=True), nullable=True)
        )
        batch_op.add_column(sa.Column('last_fault_reason', sa.String(length=500), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table('robot', schema=None) as batch_op:
        batch_op.drop_column('last_fault_reason')
        batch_op.drop_column('last_fault_at')

    with op.batch_alter_table('teleop_session', schema=None) as batch_op:
        batch_op.drop_index('uq_teleop_session_active_robot')
