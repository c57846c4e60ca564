"""Labeling endpoints: rubrics, targets, labels of five kinds, the queue, gold labels, QC.

Labelers (and admins) write labels and use the queue; supervisors and admins read every
label; a labeler reads others' labels of an item only after labeling it themself
(``backend.labeling.labels``). Tutors cannot label.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Body, Depends, Query

from backend.auth.dependencies import AdminOnly, AnyUser, LabelerOnly, Principal, SupervisorOnly
from backend.auth.dependencies import Staff as StaffOnly
from backend.auth.models import Role
from backend.dependencies import CommitOnReturnRoute, RedisDep, SessionDep, SettingsDep, on_commit
from backend.episodes import service as episodes
from backend.labeling import assignment, labels, offers, service, stats
from backend.labeling import schemas as s
from backend.labeling.models import LabelKind
from backend.rewards.dependencies import RewardJobsOnCommit
from kit.errors import Forbidden
from kit.pagination import PageParams, page_params
from kit.schemas import DbId, IsoDatetime

# Many labelers write at once: each label's transaction ends as its endpoint returns. A
# label that changes an episode's reward schedules the task's reward job after the commit.
router = APIRouter(
    prefix="/api",
    tags=["labeling"],
    route_class=CommitOnReturnRoute,
    dependencies=[RewardJobsOnCommit],
)
Page = Annotated[PageParams, Depends(page_params)]
TASK_HELP = "a task name, e.g. pick_place"
HISTORY_HELP = "true: replaced labels too"
QC_ROLES = frozenset({Role.supervisor.value, Role.admin.value})
CONFLICT: dict[int | str, dict[str, Any]] = {
    409: {"description": "a concurrent write of the same item won; send it again"}
}
NO_TASK: dict[int | str, dict[str, Any]] = {404: {"description": "no task of that name"}}


def _reads_all(principal: Principal) -> bool:
    return bool(QC_ROLES.intersection(principal.user.roles))


# --- rubrics -------------------------------------------------------------------------------


@router.get("/tasks/{task}/rubric", response_model=s.RubricPublic)
def get_current_rubric(task: str, _: AnyUser, db: SessionDep) -> s.RubricPublic:
    """The task's current (highest) rubric version."""
    row = service.task_named(db, task)
    return service.rubric_public(service.current_rubric(db, row), row.name)


@router.get("/rubrics", response_model=s.RubricsPublic, responses=NO_TASK)
def list_rubrics(
    _: AnyUser,
    db: SessionDep,
    task: Annotated[str | None, Query(max_length=64, description=TASK_HELP)] = None,
) -> s.RubricsPublic:
    """Every rubric version, by task and newest first; ``task`` narrows to one task."""
    items = service.list_rubrics(db, service.task_named(db, task) if task else None)
    return s.RubricsPublic(items=items, total=len(items))


@router.get("/rubrics/{rubric_id}", response_model=s.RubricPublic)
def get_rubric(rubric_id: DbId, _: AnyUser, db: SessionDep) -> s.RubricPublic:
    return service.get_rubric(db, rubric_id)


@router.post(
    "/tasks/{task}/rubric", response_model=s.RubricPublic, status_code=201, responses=CONFLICT
)
def create_rubric(
    task: str, body: s.RubricCreate, principal: AdminOnly, db: SessionDep
) -> s.RubricPublic:
    """A new rubric version (the previous versions stay, with the labels that answered them)."""
    row = service.task_named(db, task)
    rubric = service.create_rubric(db, row, body.questions, principal.user.id)
    return service.rubric_public(rubric, row.name)


# --- targets -------------------------------------------------------------------------------


@router.get("/tasks/{task}/label-targets", response_model=s.LabelTargetsPublic)
def get_label_targets(task: str, _: StaffOnly, db: SessionDep) -> s.LabelTargetsPublic:
    row = service.task_named(db, task)
    return service.targets_public(row, service.targets(db, row))


@router.put("/tasks/{task}/label-targets", response_model=s.LabelTargetsPublic)
def set_label_targets(
    task: str, body: s.LabelTargetsUpdate, _: AdminOnly, db: SessionDep
) -> s.LabelTargetsPublic:
    """Change the targets named in the body; the others keep theirs."""
    row = service.task_named(db, task)
    found = service.set_targets(db, row, body.model_dump(exclude_none=True))
    return service.targets_public(row, found)


# --- labels --------------------------------------------------------------------------------


def _release_offer(
    db: SessionDep, client: RedisDep, kind: LabelKind, episode_id: str, labeler_id: int
) -> None:
    on_commit(db, lambda: offers.release(client, kind.value, episode_id, labeler_id))


@router.post(
    "/episodes/{episode_id}/labels/mcq",
    response_model=s.McqLabelPublic,
    status_code=201,
    responses=CONFLICT,
)
def label_mcq(
    episode_id: str,
    body: s.McqLabelCreate,
    principal: LabelerOnly,
    db: SessionDep,
    client: RedisDep,
) -> s.McqLabelPublic:
    """Answers to every question of a rubric version of the episode's task; the score
    (weighted share of yes × 10) is computed here. Replaces your previous MCQ label."""
    label = labels.submit_mcq(db, principal.user.id, episode_id, body)
    _release_offer(db, client, LabelKind.mcq, episode_id, principal.user.id)
    return label


@router.post(
    "/episodes/{episode_id}/labels/quality",
    response_model=s.QualityLabelPublic,
    status_code=201,
    responses=CONFLICT,
)
def label_quality(
    episode_id: str,
    body: s.QualityLabelCreate,
    principal: LabelerOnly,
    db: SessionDep,
    client: RedisDep,
) -> s.QualityLabelPublic:
    label = labels.submit_quality(db, principal.user.id, episode_id, body)
    _release_offer(db, client, LabelKind.quality, episode_id, principal.user.id)
    return label


@router.post(
    "/episodes/{episode_id}/labels/thumbs",
    response_model=s.ThumbsLabelPublic,
    status_code=201,
    responses=CONFLICT,
)
def label_thumbs(
    episode_id: str,
    body: s.ThumbsLabelCreate,
    principal: LabelerOnly,
    db: SessionDep,
    client: RedisDep,
) -> s.ThumbsLabelPublic:
    """The whole set of thumbs up/down at episode times; replaces your previous set."""
    label = labels.submit_thumbs(db, principal.user.id, episode_id, body)
    _release_offer(db, client, LabelKind.thumbs, episode_id, principal.user.id)
    return label


@router.post(
    "/episodes/{episode_id}/labels/markers",
    response_model=s.MarkersLabelPublic,
    status_code=201,
    responses=CONFLICT,
)
def label_markers(
    episode_id: str,
    body: s.MarkersLabelCreate,
    principal: LabelerOnly,
    db: SessionDep,
    client: RedisDep,
) -> s.MarkersLabelPublic:
    """Your full corrected set of subtask markers (added, moved or deleted ones expressed
    as the final set); the tutor's and the simulator's markers are kept as they were."""
    label = labels.submit_markers(db, principal.user.id, episode_id, body)
    _release_offer(db, client, LabelKind.markers, episode_id, principal.user.id)
    return label


@router.post(
    "/comparisons", response_model=s.ComparisonLabelPublic, status_code=201, responses=CONFLICT
)
def compare(
    body: s.ComparisonCreate, principal: LabelerOnly, db: SessionDep
) -> s.ComparisonLabelPublic:
    """Which of two episodes of one task is the better demonstration ("tie": can't tell).
    Judging the same pair again, in either order, replaces your previous judgement."""
    return labels.submit_comparison(db, principal.user.id, body)


@router.get("/episodes/{episode_id}/labels", response_model=s.EpisodeLabelsPublic)
def episode_labels(
    episode_id: str,
    principal: StaffOnly,
    db: SessionDep,
    history: Annotated[bool, Query(description=f"{HISTORY_HELP} (supervisors and admins)")] = False,
) -> s.EpisodeLabelsPublic:
    """The episode's current labels the caller may see: supervisors and admins all, a
    labeler others' only for the kinds (comparisons: the pairs) they labeled there too."""
    reads_all = _reads_all(principal)
    if history and not reads_all:
        raise Forbidden(
            "only supervisors and admins read replaced labels of an episode",
            detail={"expected": "history=false"},
        )
    episodes.get_episode(db, episode_id)
    reader = labels.Reader(principal.user.id, reads_all)
    return labels.episode_labels(db, episode_id, reader, history=history)


@router.get("/labels", response_model=s.LabelsPublic, responses=NO_TASK)
def list_labels(
    principal: StaffOnly,
    db: SessionDep,
    page: Page,
    kind: Annotated[s.Kind, Query(description="which label kind")],
    task: Annotated[str | None, Query(max_length=64, description=TASK_HELP)] = None,
    labeler_id: DbId | None = None,
    episode_id: Annotated[str | None, Query(max_length=36)] = None,
    history: Annotated[bool, Query(description=f"{HISTORY_HELP} (labelers: their own)")] = False,
    order: Annotated[
        Literal["oldest", "newest"], Query(description="oldest first (the default) or newest")
    ] = "oldest",
) -> s.LabelsPublic:
    """Labels of one kind, oldest first (QC, export) or newest first (``order=newest``: a
    labeler's recent work). Labelers list only their own."""
    if not _reads_all(principal):
        if labeler_id not in (None, principal.user.id):
            raise Forbidden(
                "labelers list only their own labels",
                detail={"expected": f"labeler_id={principal.user.id} or none"},
            )
        labeler_id = principal.user.id
    task_id = service.task_named(db, task).id if task else None
    f = labels.LabelFilter(task_id, labeler_id, episode_id, history)
    items, total = labels.list_labels(
        db, LabelKind(kind), f, limit=page.limit, offset=page.offset, newest_first=order == "newest"
    )
    return s.LabelsPublic(items=items, total=total)


# --- queue ---------------------------------------------------------------------------------


@router.get("/label/queue", response_model=s.QueuePublic)
def label_queue(
    principal: LabelerOnly,
    db: SessionDep,
    since: Annotated[
        IsoDatetime | None,
        Query(description="ISO 8601; also count your labels given since then (e.g. today)"),
    ] = None,
) -> s.QueuePublic:
    """Per task and kind: the target, how many episodes are below it, how many of those
    you may be given, and how many you labeled (in all, and since ``since``)."""
    return assignment.queue(db, principal.user.id, since)


@router.get(
    "/label/next",
    response_model=s.NextItem,
    responses={404: {"description": "no task of that name, or nothing_to_label"}},
)
def next_to_label(
    principal: LabelerOnly,
    db: SessionDep,
    client: RedisDep,
    settings: SettingsDep,
    task: Annotated[str, Query(max_length=64, description=TASK_HELP)],
    kind: Annotated[s.Kind, Query(description="which label kind")],
) -> Any:
    """The next episode (or pair, for comparisons) for you: oldest first among those
    below target, never your own, never one you already labeled with this kind. Two
    labelers asking at once are given different episodes while that leaves one below
    target; 404 ``nothing_to_label`` when nothing is left for you."""
    row = service.task_named(db, task)
    return assignment.next_item(
        db, client, row, LabelKind(kind), principal.user.id, pairing=settings.pairing
    )


# --- gold ----------------------------------------------------------------------------------


@router.post(
    "/episodes/{episode_id}/gold",
    response_model=s.GoldPublic,
    status_code=201,
    responses=CONFLICT,
)
def set_gold(
    episode_id: str,
    body: Annotated[s.GoldCreate, Body()],
    principal: AdminOnly,
    db: SessionDep,
) -> s.GoldPublic:
    """The episode's expected answer of one kind (replacing a previous one); labelers'
    labels of that kind are scored against it in ``GET /api/labelers/stats``."""
    return s.GoldPublic.model_validate(service.put_gold(db, episode_id, body, principal.user.id))


@router.get("/episodes/{episode_id}/gold", response_model=s.GoldLabelsPublic)
def get_gold(episode_id: str, _: SupervisorOnly, db: SessionDep) -> s.GoldLabelsPublic:
    items = [s.GoldPublic.model_validate(g) for g in service.gold_labels(db, episode_id)]
    return s.GoldLabelsPublic(episode_id=episode_id, items=items)


@router.delete("/episodes/{episode_id}/gold/{kind}", response_model=s.GoldLabelsPublic)
def delete_gold(
    episode_id: str,
    kind: Literal["mcq", "quality", "thumbs", "markers"],
    _: AdminOnly,
    db: SessionDep,
) -> s.GoldLabelsPublic:
    """The episode is gold no longer for ``kind``; answers the gold labels left."""
    service.remove_gold(db, episode_id, kind)
    items = [s.GoldPublic.model_validate(g) for g in service.gold_labels(db, episode_id)]
    return s.GoldLabelsPublic(episode_id=episode_id, items=items)


# --- quality control -----------------------------------------------------------------------


@router.get("/labelers/stats", response_model=s.LabelerStatsPublic, responses=NO_TASK)
def labeler_stats(
    principal: StaffOnly,
    db: SessionDep,
    task: Annotated[str | None, Query(max_length=64, description=TASK_HELP)] = None,
) -> s.LabelerStatsPublic:
    """Per labeler: labels per kind, pace, agreement with gold and with other labelers;
    per kind Krippendorff's α among all labelers. A labeler gets only their own row."""
    row = service.task_named(db, task) if task else None
    only = None if _reads_all(principal) else principal.user.id
    return stats.labeler_stats(db, row, only)
