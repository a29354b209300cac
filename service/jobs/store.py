"""The job store: one SQLite file, its concerns side by side (records, the queue, admission,
groups), each in a module of its own over one connection per thread (service.jobs.database)."""
from __future__ import annotations

from .admission import Admission
from .groups import Groups
from .queue import Queue
from .records import Records


class Store(Records, Queue, Admission, Groups):
    """What the web process, the supervisors and the workers open: `Store(path).init()`."""

    def init(self) -> Store:
        """Create the file and its tables (idempotent) and drop groups whose members are all gone."""
        self.create_tables()
        self.prune_groups()
        return self
