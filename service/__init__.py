"""pdimpact HTTP job service: FastAPI routes, SQLite job queue, worker processes, PNG rendering.

Importing the package imports nothing heavy; `service.server.serve` starts it all.
"""
