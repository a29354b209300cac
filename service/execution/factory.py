"""The executor a service's settings ask for.

`PDIMPACT_EXECUTOR=local` (default): the service's own worker processes
(service.execution.local.LocalExecutor). `dask://HOST:PORT`: tasks on a Dask cluster, driven from
a thread of this service (service.execution.dask.DaskExecutor).
"""
from __future__ import annotations

from ..config import Settings
from ..jobs.store import Store
from .executor import Executor


def create_executor(settings: Settings, store: Store) -> Executor:
    if settings.dask_address is not None:
        from .dask import DaskExecutor  # imports distributed only when asked for

        return DaskExecutor(settings, store)
    from .local import LocalExecutor

    return LocalExecutor(settings, store)
