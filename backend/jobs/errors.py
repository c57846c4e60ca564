"""Errors of the job domain.

``JobNotFound`` crosses the API (404). ``JobStopped`` and its subclasses never do: a running
attempt raises them on itself when the job row says it should stop.
"""

from __future__ import annotations

from kit.errors import NotFound


class JobNotFound(NotFound):
    """No job row with the given id."""

    def __init__(self, job_id: str) -> None:
        super().__init__(f"no job with id {job_id!r}", detail={"expected": "a job id (UUID)"})
        self.job_id = job_id


class JobStopped(Exception):
    """The running attempt no longer owns its job and must stop without publishing."""


class JobCancelled(JobStopped):
    """The job was cancelled while this attempt ran."""


class JobSuperseded(JobStopped):
    """A later attempt took the job over (this one was presumed dead), or it already ended."""
