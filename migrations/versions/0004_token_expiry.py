"""api token expiry; tokens of deactivated users revoked

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-17 18:30:00.000000
"""

from alembic import op
import sqlalchemy as sa
import backend.db


revision = '0004'
down_revision = '0003'
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table('api_token', schema=None) as batch_op:
        batch_op.add_column(
            sa.Column('expires_at', backend.db.UTCDateTime(timezone=True), nullable=True)
        )

    # Deactivation used to revoke only browser sessions, so reactivating a user revived
    # their tokens; revoke what deactivated users still hold, as deactivation now does.
    user = sa.table('user', sa.column('id', sa.Integer), sa.column('is_active', sa.Boolean))
    token = sa.table(
        'api_token',
        sa.column('user_id', sa.Integer),
        sa.column('revoked_at', backend.db.UTCDateTime(timezone=True)),
    )
    inactive = sa.select(user.c.id).where(user.c.is_active == sa.false())
    op.execute(
        token.update()
        .where(token.c.revoked_at.is_(None), token.c.user_id.in_(inactive))
        .values(revoked_at=backend.db.utcnow())
    )


def downgrade() -> None:
    with op.batch_alter_table('api_token', schema=None) as batch_op:
        batch_op.drop_column('expires_at')
