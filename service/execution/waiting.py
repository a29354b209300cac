"""Why a queued job is not running yet, in words (GET /jobs/{id} `waiting_for`): the executor's
own state first, then room for the job's result, then the queue. Each reasons function reads the
disk and the running jobs once, on the first job asked about, for every job asked about (GET /jobs
lists many)."""
from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from ..faults import result_room
from ..jobs.queue import SPACE_MARGIN
from ..jobs.store import Store

Reasons = Callable[[dict], "str | None"]


def room_reasons(store: Store, folder: Path, min_free_bytes: int) -> Reasons:
    """Why each queued job waits for room for its result (None when it fits), from one look at the
    disk and the running jobs' reservations."""
    left: list[int | None] = []

    def reason(job: dict) -> str | None:
        need = int((job.get("need_bytes") or 0) * SPACE_MARGIN)
        if not need:
            return None
        if not left:
            room = result_room(folder, min_free_bytes)
            left.append(None if room is None else int(room - store.reserved()))
        room_left = left[0]
        if room_left is None or need <= room_left:
            return None
        return (f"its result needs about {need} bytes (estimate with margin) and the data folder has room for "
                f"{max(room_left, 0)} beside the running jobs' results and PDIMPACT_MIN_FREE_BYTES ({min_free_bytes}); "
                f"it stays queued and starts once space is freed")
    return reason


def queue_reasons(store: Store, slots: int, what: str) -> Callable[[dict], str]:
    """Why a queued job waits while its executor is ready: all slots busy, the same scene running
    elsewhere (it then takes that result), or just not claimed yet (within a poll)."""
    running: list[dict] | None = None

    def reason(job: dict) -> str:
        nonlocal running
        if running is None:
            running = store.running()
        if any(r["scene_hash"] == job["scene_hash"] and r["engine_version"] == job["engine_version"] for r in running):
            return "the same scene is running in another job; this one takes its result when that ends"
        if len(running) >= slots:
            return f"all {slots} {what}(s) are running jobs; it starts when one is free"
        return f"a free {what} is about to pick it up"
    return reason


def waiting_reasons(fixed: str | None, store: Store, folder: Path, min_free_bytes: int, slots: int,
                    what: str) -> Reasons:
    """An executor's waiting reasons: its own state (`fixed`, None when it is ready) for every job,
    else per job the room for its result, then the queue (slots of kind `what`)."""
    if fixed is not None:
        return lambda job: fixed
    room = room_reasons(store, folder, min_free_bytes)
    queue = queue_reasons(store, slots, what)
    return lambda job: room(job) or queue(job)
