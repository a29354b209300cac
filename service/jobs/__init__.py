"""Job records and the work queue in one SQLite file: records, the queue (claim, heartbeat, reap),
admission caps and groups of member jobs (ensembles), each a concern of its own over one
database (service.jobs.store.Store brings them together). No web imports: workers use it.
"""
