"""Who runs the queued jobs: an executor base (service.execution.executor) that owns the data
folder's lock, supervision and the reasons a job waits, and its two kinds, the service's own
worker processes (local) and a Dask cluster (dask). Workers import no web framework.
"""
