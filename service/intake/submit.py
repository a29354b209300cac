"""A submitted scene becomes a job: validated, then the idempotency key's earlier job, a cached
result, or a new queued record (with member records for an ensemble)."""
from __future__ import annotations

import sqlite3

import engine

from ..config import Settings
from ..faults import check_space, insufficient_storage, is_disk_full
from ..jobs.admission import QueueFull
from ..jobs.ids import new_job_id
from ..jobs.store import Store
from ..problems import ProblemError
from ..results.files import remove_job_files
from ..results.integrity import reuse_cached
from .estimate import estimate
from .limits import accepted_time_step, check_impact, check_limits, check_run_limits, result_bytes
from .scene_request import SceneRejected, build_scene

RETRY_AFTER_S = 30  # what a 429 asks a client to wait: queued work drains at minutes per standard job


def _key_reused() -> ProblemError:
    return ProblemError(422, "idempotency-key-reused", "Idempotency-Key reused",
                        "this Idempotency-Key was used for a different scene; use a new key")


def _queue_full(e: QueueFull, field: str = "ensemble", fewer: str = "fewer ensemble members") -> ProblemError:
    """429 while the queue is full; 422 naming the cap (and `field`) for a request that alone is
    over it (fewer: what the client may ask for instead)."""
    if e.adding > e.limit:  # waiting would not help: this request alone is over the cap
        msg = (f"this request queues {e.adding} jobs, over {e.scope} cap of {e.limit} queued jobs "
               f"(PDIMPACT_MAX_QUEUED, PDIMPACT_MAX_QUEUED_PER_CLIENT): use {fewer}")
        return ProblemError(422, "over-queue-cap", "Over the queue cap", msg,
                            errors=[{"field": field, "message": msg, "allowed": {"le": e.limit}}],
                            limit={"max_queued": e.limit})
    return ProblemError(429, "queue-full", "Queue full",
                        f"{e.scope} queue holds {e.queued} of at most {e.limit} queued jobs and this request adds "
                        f"{e.adding}; retry later", headers={"Retry-After": str(RETRY_AFTER_S)},
                        limit=e.limit, queued=e.queued)


def new_record(store: Store, settings: Settings, scene, body, key: str | None = None,
               cache: bool = True, client: str | None = None) -> dict:
    """A queued job record for the scene, or (cache) a succeeded one sharing a cached result."""
    h, version = scene.scene_hash(), engine.__version__
    record = {"id": new_job_id(), "status": "queued", "scene": scene.model_dump(mode="json"),
              "scene_hash": h, "engine_version": version, "preset": scene.preset,
              "request": body, "idempotency_key": key, "end_time": scene.cap_time, "client": client,
              "label": body.get("label") if isinstance(body, dict) else None,
              "need_bytes": result_bytes(scene)}
    # a good earlier result is shared; a bad one is marked and the scene is simulated again
    shared = reuse_cached(store, h, version, settings.results_dir, record["id"]) if cache else None
    if shared is not None:
        hit, now = shared["hit"], shared["hit"]["finished_at"]
        record.update(status="succeeded", cached=1, cached_from=hit["id"], result=hit["result"],
                      result_path=str(shared["path"]), progress=1.0, simulated_time=hit["simulated_time"],
                      started_at=now, finished_at=now, result_size=shared["size"],
                      result_sha256=shared["sha256"])
    return record


def checked_scene(settings: Settings, body):
    """(scene, members, dt) of a body within the service's limits; 422 ProblemError otherwise."""
    try:
        scene, members = build_scene(body)
        check_impact(scene)
        for sc in (members[:1] or [scene]):  # members differ only by their impact point
            check_limits(sc, settings.max_points, settings.max_end_time, settings.max_bonds)
        dt = accepted_time_step(scene)
        for sc in (members[:1] or [scene]):
            check_run_limits(sc, dt, settings.max_steps, settings.max_snapshot_bytes)
    except SceneRejected as e:
        kind = "scene-too-large" if e.limit else "invalid-scene"
        raise ProblemError(422, kind, e.title, e.detail, errors=e.errors, limit=e.limit) from None
    return scene, members, dt


def cost(store: Store, settings: Settings, scene, members: list, dt: float) -> dict:
    """The estimate of a checked scene on this service's workers (service.intake.estimate)."""
    return estimate(members[0] if members else scene, dt, len(members), store.recent_runs(), settings.threads)


def scene_estimate(store: Store, settings: Settings, body) -> dict:
    """POST /estimate: what POST /jobs would accept, priced, without queueing anything."""
    return cost(store, settings, *checked_scene(settings, body))


def submit(store: Store, settings: Settings, body, key: str | None, client: str | None = None,
           priced: dict | None = None) -> tuple[dict, bool]:
    """(job, replayed). With "ensemble": N, the job is an ensemble of N member jobs (engine.ensemble).
    A new job that would pass settings.max_queued, or the client's max_queued_per_client, is 429.
    priced: a dict that receives the scene's "estimate" (service.intake.estimate)."""
    scene, members, dt = checked_scene(settings, body)
    if priced is not None:
        priced["estimate"] = cost(store, settings, scene, members, dt)
    try:
        return _submit(store, settings, body, key, scene, members, client)
    except sqlite3.OperationalError as e:
        if is_disk_full(e):
            raise insufficient_storage(f"the job database cannot grow ({e}); new jobs are refused until "
                                       f"space is freed in the data folder") from None
        raise


def replayed(store: Store, key: str | None, scene_hash: str) -> dict | None:
    """The record an earlier request with this Idempotency-Key made (None: none, or no key); 422
    when that request was for another scene (or sweep)."""
    if key is None:
        return None
    prior = store.by_idempotency_key(key)
    if prior is not None and prior["scene_hash"] != scene_hash:
        raise _key_reused()
    return prior


def _submit(store: Store, settings: Settings, body, key: str | None, scene, members,
            client: str | None) -> tuple[dict, bool]:
    h = scene.scene_hash() + (f"-x{len(members)}" if members else "")
    prior = replayed(store, key, h)
    if prior is not None:
        return prior, True
    check_space(settings.data, settings.min_free_bytes)  # 507 while the disk is (nearly) full
    record = new_record(store, settings, scene, body, key, cache=not members, client=client)
    member_records = [new_record(store, settings, sc, None, client=client) for sc in members]
    if members:  # the parent runs nothing: a record of its own kind, never claimed
        record.update(kind="ensemble", scene_hash=h, members=[m["id"] for m in member_records])
    try:
        job, created = store.insert(record, member_records,
                                    admit=(client, settings.max_queued, settings.max_queued_per_client))
    except QueueFull as e:
        for r in [record, *member_records]:  # cached members may have linked files already
            remove_job_files(settings.results_dir, r["id"])
        raise _queue_full(e) from None
    except Exception:  # nothing recorded: drop the files a cache hit linked for it
        for r in [record, *member_records]:
            remove_job_files(settings.results_dir, r["id"])
        raise
    if not created:  # a concurrent retry with the same key won the race
        for r in [record, *member_records]:
            remove_job_files(settings.results_dir, r["id"])
        if job["scene_hash"] != h:
            raise _key_reused()
    return job, not created
