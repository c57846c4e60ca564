"""Schemathesis hooks of tests/backend/test_api_contract.py, loaded through SCHEMATHESIS_HOOKS.

The run calls every operation with the caller's own token, including ``DELETE
/api/auth/tokens/{token_id}`` and ``PATCH /api/users/{user_id}``: generated ids that name the
caller's own token or account would revoke, deactivate or demote it halfway through, and
every later call would be a 401. Those ids are swapped for one that matches no row; every
other id (and every other account) is left to the generator.
"""

from __future__ import annotations

import os
from typing import Any

import schemathesis

# Path parameter name → environment variable holding the caller's own id.
OWN_IDS = {"token_id": "CONTRACT_OWN_TOKEN_ID", "user_id": "CONTRACT_OWN_USER_ID"}
NO_SUCH_ROW = 2**62


@schemathesis.hook
def before_call(context: Any, case: Any, kwargs: dict[str, Any]) -> None:
    params = case.path_parameters or {}
    for name, variable in OWN_IDS.items():
        own = os.environ.get(variable)
        if own and name in params and str(params[name]) == own:
            params[name] = NO_SUCH_ROW
