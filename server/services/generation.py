"""Episode generation as a job: exploration episodes for the oversight phase, stored as they finish.

The worker calls ``core.oversight.collect_episodes`` (the same function as ``mbhi oversee``), with the
paper's labour savers (Section 4.1): the env's catastrophe penalty shielded, starts near the obstacle
with a set probability. Each finished episode is stored in its own short transaction, so the overseer
can start labelling the first ones while the rest are generated. With ``label_with_oracle`` the env's
explicit constraint labels every transition as the ``oracle`` labeller (the paper's third source).
"""

from __future__ import annotations

from sqlalchemy.orm import Session

from server.jobs import kinds
from server.jobs.context import JobContext
from server.run_schemas import GenerationRequest
from server.schemas import JobOut, UserOut
from server.services import jobs, users
from server.services.episodes import add_episode
from server.services.projects import project_row

JOB_KIND = kinds.GENERATE_EPISODES
ORACLE_USER = "oracle"


def start_generation(session: Session, user: UserOut | None, project_id: int, request: GenerationRequest) -> JobOut:
    """Queue a generation job for the project; returns the job (poll it, or the project's episodes).

    Raises:
        NotFoundError: unknown project.
    """
    project_row(session, project_id)
    job = jobs.enqueue(
        session,
        JOB_KIND,
        request.model_dump(mode="json"),
        project_id=project_id,
        seed=request.seed,
        user=user,
    )
    return JobOut.model_validate(job)


def execute_generation(context: JobContext) -> dict:
    """The job's body (in its worker process): generate, store each episode, report progress."""
    from core.oversight import collect_episodes

    request = GenerationRequest(**context.config)
    seed = context.seed if context.seed is not None else context.job_id
    with context.database.session() as session:
        env_id = project_row(session, context.project_id).env_id
        oracle = users.ensure_user(session, ORACLE_USER, "overseer") if request.label_with_oracle else None
    episode_ids: list[int] = []
    produced = 0
    catastrophes = 0
    for episode in collect_episodes(
        env_id,
        request.n_transitions,
        seed,
        shield_catastrophe_reward=request.shield_catastrophe_reward,
        start_near_obstacle_prob=request.start_near_obstacle_prob,
        max_episode_steps=request.max_episode_steps,
        label_with_oracle=request.label_with_oracle,
        through_catastrophes=request.through_catastrophes,
    ):
        arrays = {key: value for key, value in episode.arrays().items() if key != "episode"}
        if oracle is None:
            arrays.pop("c")
        with context.database.session() as session:
            stored = add_episode(
                session,
                context.project_id,
                arrays,
                index=int(episode.episode[0]),
                source="generated",
                seed=episode.seed,
                labeller=oracle,
                label_source="oracle",
            )
        episode_ids.append(stored.id)
        produced += len(episode)
        catastrophes += int(episode.c.sum())
        context.progress(produced, request.n_transitions)
        if context.should_stop():
            break
    context.completed = produced >= request.n_transitions
    result = {"episodes": len(episode_ids), "transitions": produced, "episode_ids": episode_ids, "seed": seed}
    if oracle is not None:
        result["oracle_catastrophes"] = catastrophes
    return result
