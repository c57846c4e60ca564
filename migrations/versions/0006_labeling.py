"""labeling: rubrics, label targets, the five label tables, gold labels

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-17 19:28:06.626580

Each label table holds at most one current label (superseded_at IS NULL) per labeler and
episode (comparisons: per labeler and unordered pair), kept by a partial unique index; the
queue counts current labels per episode through (episode_id, superseded_at).
"""

from alembic import op
import sqlalchemy as sa
import backend.db


revision = '0006'
down_revision = '0005'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('label_target',
    sa.Column('task_id', sa.Integer(), nullable=False),
    sa.Column('kind', sa.String(length=16), nullable=False),
    sa.Column('target', sa.Integer(), nullable=False),
    sa.ForeignKeyConstraint(['task_id'], ['task.id'], name=op.f('fk_label_target_task_id_task'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('task_id', 'kind', name=op.f('pk_label_target'))
    )
    op.create_table('rubric',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('task_id', sa.Integer(), nullable=False),
    sa.Column('version', sa.Integer(), nullable=False),
    sa.Column('questions', sa.JSON(), nullable=False),
    sa.Column('created_by', sa.Integer(), nullable=True),
    sa.Column('created_at', backend.db.UTCDateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['created_by'], ['user.id'], name=op.f('fk_rubric_created_by_user'), ondelete='SET NULL'),
    sa.ForeignKeyConstraint(['task_id'], ['task.id'], name=op.f('fk_rubric_task_id_task'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_rubric')),
    sa.UniqueConstraint('task_id', 'version', name='uq_rubric_task_id_version')
    )
    with op.batch_alter_table('rubric', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_rubric_task_id'), ['task_id'], unique=False)

    op.create_table('gold_label',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('episode_id', sa.String(length=36), nullable=False),
    sa.Column('kind', sa.String(length=16), nullable=False),
    sa.Column('expected', sa.JSON(), nullable=False),
    sa.Column('created_by', sa.Integer(), nullable=True),
    sa.Column('created_at', backend.db.UTCDateTime(timezone=True), nullable=False),
    sa.Column('superseded_at', backend.db.UTCDateTime(timezone=True), nullable=True),
    sa.ForeignKeyConstraint(['created_by'], ['user.id'], name=op.f('fk_gold_label_created_by_user'), ondelete='SET NULL'),
    sa.ForeignKeyConstraint(['episode_id'], ['episode.id'], name=op.f('fk_gold_label_episode_id_episode'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_gold_label'))
    )
    with op.batch_alter_table('gold_label', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_gold_label_episode_id'), ['episode_id'], unique=False)
        batch_op.create_index('uq_gold_label_current', ['episode_id', 'kind'], unique=True, sqlite_where=sa.text('superseded_at IS NULL'), postgresql_where=sa.text('superseded_at IS NULL'))

    op.create_table('label_comparison',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('labeler_id', sa.Integer(), nullable=False),
    sa.Column('task_id', sa.Integer(), nullable=False),
    sa.Column('left_episode_id', sa.String(length=36), nullable=False),
    sa.Column('right_episode_id', sa.String(length=36), nullable=False),
    sa.Column('pair_key', sa.String(length=80), nullable=False),
    sa.Column('winner', sa.String(length=8), nullable=False),
    sa.Column('created_at', backend.db.UTCDateTime(timezone=True), nullable=False),
    sa.Column('superseded_at', backend.db.UTCDateTime(timezone=True), nullable=True),
    sa.Column('seconds_spent', sa.Float(), nullable=True),
    sa.ForeignKeyConstraint(['labeler_id'], ['user.id'], name=op.f('fk_label_comparison_labeler_id_user')),
    sa.ForeignKeyConstraint(['left_episode_id'], ['episode.id'], name=op.f('fk_label_comparison_left_episode_id_episode'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['right_episode_id'], ['episode.id'], name=op.f('fk_label_comparison_right_episode_id_episode'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['task_id'], ['task.id'], name=op.f('fk_label_comparison_task_id_task')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_label_comparison'))
    )
    with op.batch_alter_table('label_comparison', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_label_comparison_labeler_id'), ['labeler_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_label_comparison_left_episode_id'), ['left_episode_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_label_comparison_right_episode_id'), ['right_episode_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_label_comparison_task_id'), ['task_id'], unique=False)
        batch_op.create_index('uq_label_comparison_current', ['pair_key', 'labeler_id'], unique=True, sqlite_where=sa.text('superseded_at IS NULL'), postgresql_where=sa.text('superseded_at IS NULL'))

    op.create_table('label_marker',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('episode_id', sa.String(length=36), nullable=False),
    sa.Column('labeler_id', sa.Integer(), nullable=False),
    sa.Column('markers', sa.JSON(), nullable=False),
    sa.Column('created_at', backend.db.UTCDateTime(timezone=True), nullable=False),
    sa.Column('superseded_at', backend.db.UTCDateTime(timezone=True), nullable=True),
    sa.Column('seconds_spent', sa.Float(), nullable=True),
    sa.ForeignKeyConstraint(['episode_id'], ['episode.id'], name=op.f('fk_label_marker_episode_id_episode'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['labeler_id'], ['user.id'], name=op.f('fk_label_marker_labeler_id_user')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_label_marker'))
    )
    with op.batch_alter_table('label_marker', schema=None) as batch_op:
        batch_op.create_index('ix_label_marker_episode_id_superseded_at', ['episode_id', 'superseded_at'], unique=False)
        batch_op.create_index(batch_op.f('ix_label_marker_labeler_id'), ['labeler_id'], unique=False)
        batch_op.create_index('uq_label_marker_current', ['episode_id', 'labeler_id'], unique=True, sqlite_where=sa.text('superseded_at IS NULL'), postgresql_where=sa.text('superseded_at IS NULL'))

    op.create_table('label_mcq',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('episode_id', sa.String(length=36), nullable=False),
    sa.Column('labeler_id', sa.Integer(), nullable=False),
    sa.Column('rubric_id', sa.Integer(), nullable=False),
    sa.Column('answers', sa.JSON(), nullable=False),
    sa.Column('score', sa.Float(), nullable=False),
    sa.Column('created_at', backend.db.UTCDateTime(timezone=True), nullable=False),
    sa.Column('superseded_at', backend.db.UTCDateTime(timezone=True), nullable=True),
    sa.Column('seconds_spent', sa.Float(), nullable=True),
    sa.ForeignKeyConstraint(['episode_id'], ['episode.id'], name=op.f('fk_label_mcq_episode_id_episode'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['labeler_id'], ['user.id'], name=op.f('fk_label_mcq_labeler_id_user')),
    sa.ForeignKeyConstraint(['rubric_id'], ['rubric.id'], name=op.f('fk_label_mcq_rubric_id_rubric')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_label_mcq'))
    )
    with op.batch_alter_table('label_mcq', schema=None) as batch_op:
        batch_op.create_index('ix_label_mcq_episode_id_superseded_at', ['episode_id', 'superseded_at'], unique=False)
        batch_op.create_index(batch_op.f('ix_label_mcq_labeler_id'), ['labeler_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_label_mcq_rubric_id'), ['rubric_id'], unique=False)
        batch_op.create_index('uq_label_mcq_current', ['episode_id', 'labeler_id'], unique=True, sqlite_where=sa.text('superseded_at IS NULL'), postgresql_where=sa.text('superseded_at IS NULL'))

    op.create_table('label_quality',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('episode_id', sa.String(length=36), nullable=False),
    sa.Column('labeler_id', sa.Integer(), nullable=False),
    sa.Column('quality', sa.String(length=8), nullable=False),
    sa.Column('created_at', backend.db.UTCDateTime(timezone=True), nullable=False),
    sa.Column('superseded_at', backend.db.UTCDateTime(timezone=True), nullable=True),
    sa.Column('seconds_spent', sa.Float(), nullable=True),
    sa.ForeignKeyConstraint(['episode_id'], ['episode.id'], name=op.f('fk_label_quality_episode_id_episode'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['labeler_id'], ['user.id'], name=op.f('fk_label_quality_labeler_id_user')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_label_quality'))
    )
    with op.batch_alter_table('label_quality', schema=None) as batch_op:
        batch_op.create_index('ix_label_quality_episode_id_superseded_at', ['episode_id', 'superseded_at'], unique=False)
        batch_op.create_index(batch_op.f('ix_label_quality_labeler_id'), ['labeler_id'], unique=False)
        batch_op.create_index('uq_label_quality_current', ['episode_id', 'labeler_id'], unique=True, sqlite_where=sa.text('superseded_at IS NULL'), postgresql_where=sa.text('superseded_at IS NULL'))

    op.create_table('label_thumbs',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('episode_id', sa.String(length=36), nullable=False),
    sa.Column('labeler_id', sa.Integer(), nullable=False),
    sa.Column('events', sa.JSON(), nullable=False),
    sa.Column('created_at', backend.db.UTCDateTime(timezone=True), nullable=False),
    sa.Column('superseded_at', backend.db.UTCDateTime(timezone=True), nullable=True),
    sa.Column('seconds_spent', sa.Float(), nullable=True),
    sa.ForeignKeyConstraint(['episode_id'], ['episode.id'], name=op.f('fk_label_thumbs_episode_id_episode'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['labeler_id'], ['user.id'], name=op.f('fk_label_thumbs_labeler_id_user')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_label_thumbs'))
    )
    with op.batch_alter_table('label_thumbs', schema=None) as batch_op:
        batch_op.create_index('ix_label_thumbs_episode_id_superseded_at', ['episode_id', 'superseded_at'], unique=False)
        batch_op.create_index(batch_op.f('ix_label_thumbs_labeler_id'), ['labeler_id'], unique=False)
        batch_op.create_index('uq_label_thumbs_current', ['episode_id', 'labeler_id'], unique=True, sqlite_where=sa.text('superseded_at IS NULL'), postgresql_where=sa.text('superseded_at IS NULL'))


def downgrade() -> None:
    with op.batch_alter_table('label_thumbs', schema=None) as batch_op:
        batch_op.drop_index('uq_label_thumbs_current', sqlite_where=sa.text('superseded_at IS NULL'), postgresql_where=sa.text('superseded_at IS NULL'))
        batch_op.drop_index(batch_op.f('ix_label_thumbs_labeler_id'))
        batch_op.drop_index('ix_label_thumbs_episode_id_superseded_at')

    op.drop_table('label_thumbs')
    with op.batch_alter_table('label_quality', schema=None) as batch_op:
        batch_op.drop_index('uq_label_quality_current', sqlite_where=sa.text('superseded_at IS NULL'), postgresql_where=sa.text('superseded_at IS NULL'))
        batch_op.drop_index(batch_op.f('ix_label_quality_labeler_id'))
        batch_op.drop_index('ix_label_quality_episode_id_superseded_at')

    op.drop_table('label_quality')
    with op.batch_alter_table('label_mcq', schema=None) as batch_op:
        batch_op.drop_index('uq_label_mcq_current', sqlite_where=sa.text('superseded_at IS NULL'), postgresql_where=sa.text('superseded_at IS NULL'))
        batch_op.drop_index(batch_op.f('ix_label_mcq_rubric_id'))
        batch_op.drop_index(batch_op.f('ix_label_mcq_labeler_id'))
        batch_op.drop_index('ix_label_mcq_episode_id_superseded_at')

    op.drop_table('label_mcq')
    with op.batch_alter_table('label_marker', schema=None) as batch_op:
        batch_op.drop_index('uq_label_marker_current', sqlite_where=sa.text('superseded_at IS NULL'), postgresql_where=sa.text('superseded_at IS NULL'))
        batch_op.drop_index(batch_op.f('ix_label_marker_labeler_id'))
        batch_op.drop_index('ix_label_marker_episode_id_superseded_at')

    op.drop_table('label_marker')
    with op.batch_alter_table('label_comparison', schema=None) as batch_op:
        batch_op.drop_index('uq_label_comparison_current', sqlite_where=sa.text('superseded_at IS NULL'), postgresql_where=sa.text('superseded_at IS NULL'))
        batch_op.drop_index(batch_op.f('ix_label_comparison_task_id'))
        batch_op.drop_index(batch_op.f('ix_label_comparison_right_episode_id'))
        batch_op.drop_index(batch_op.f('ix_label_comparison_left_episode_id'))
        batch_op.drop_index(batch_op.f('ix_label_comparison_labeler_id'))

    op.drop_table('label_comparison')
    with op.batch_alter_table('gold_label', schema=None) as batch_op:
        batch_op.drop_index('uq_gold_label_current', sqlite_where=sa.text('superseded_at IS NULL'), postgresql_where=sa.text('superseded_at IS NULL'))
        batch_op.drop_index(batch_op.f('ix_gold_label_episode_id'))

    op.drop_table('gold_label')
    with op.batch_alter_table('rubric', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_rubric_task_id'))

    op.drop_table('rubric')
    op.drop_table('label_target')
