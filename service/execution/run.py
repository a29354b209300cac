"""The run of a claimed job, whoever runs it: the scene validated, its model built and simulated
under a control (progress out, stop in). A local worker and a Dask task both call run_claimed and
differ only in where the result goes (service.results.recording)."""
from __future__ import annotations

from typing import TYPE_CHECKING

from ..results.recording import RunEnd, problem_for
from .control import RunControl

if TYPE_CHECKING:
    from engine.result import Result


def run_claimed(job_id: str, scene: dict, control: RunControl) -> tuple[RunEnd, Result | None]:
    """(how the run ended, the Result of a succeeded one). The engine's refusal or failure becomes
    the job's problem; a stop carries the control's reason."""
    from engine import Cancelled, Scene, simulate
    from engine.model import build_model

    try:
        parsed = Scene.model_validate(scene)  # its own numerics.threads is capped by NUMBA_NUM_THREADS
        result = simulate(parsed, progress=control, should_stop=control.should_stop, model=build_model(parsed))
    except Cancelled:
        return RunEnd("stopped", reason=control.reason), None
    except Exception as e:
        return RunEnd("failed", problem=problem_for(e, job_id)), None
    return RunEnd("succeeded", summary=result.summary()), result
