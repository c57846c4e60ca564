"""Every domain's ORM models, for what needs the whole schema: Alembic and ``create_all``.

No domain imports this module, so ``backend.db`` (the engine and ``Base``) stays below
the domains and a domain's ``models.py`` may import ``backend.db`` without a circle.
"""

from __future__ import annotations

import backend.auth.models
import backend.datasets.models
import backend.episodes.models
import backend.fleet.models
import backend.jobs.models
import backend.labeling.models
import backend.policies.models
import backend.queue.models
import backend.rewards.models
import backend.supervision.models  # noqa: F401
from backend.db import Base

# ``Base.metadata`` with every table registered.
metadata = Base.metadata

__all__ = ["metadata"]
