"""The labeling domain's 422: one failing field, in the shape of FastAPI's validation errors."""

from __future__ import annotations

from kit.errors import InvalidInput, NotFound


def invalid_field(field: str, message: str, expected: object = None) -> InvalidInput:
    """An ``InvalidInput`` whose detail names ``field`` (``body.answers.grasp_ok``) the way a
    schema validation error does, so clients handle both alike."""
    entry: dict[str, object] = {"field": field, "message": message, "type": "invalid"}
    if expected is not None:
        entry["expected"] = expected
    return InvalidInput(f"{field}: {message}", detail=[entry])


class NothingToLabel(NotFound):
    """The labeling queue is empty for this labeler, task and kind."""

    code = "nothing_to_label"
