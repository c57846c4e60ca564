"""episode policy: the policy (id and version) that drove a policy episode

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-17 23:00:00.000000

"""

from alembic import op
import sqlalchemy as sa


revision = '0009'
down_revision = '0008'
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table('episode', schema=None) as batch_op:
        batch_op.add_column(sa.Column('policy_id', sa.String(length=36), nullable=True))
        batch_op.add_column(sa.Column('policy_version', sa.String(length=64), nullable=True))
        batch_op.create_index(batch_op.f('ix_episode_policy_id'), ['policy_id'], unique=False)


def downgrade() -> None:
    with op.batch_alter_table('episode', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_episode_policy_id'))
        batch_op.drop_column('policy_version')
        batch_op.drop_column('policy_id')
