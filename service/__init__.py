"""pdimpact HTTP job service: the web front (service.http), the job store and queue
(service.jobs), what a submitted body becomes (service.intake), who runs the jobs
(service.execution) and what a finished job leaves (service.results). docs/architecture.md draws
the house and which folder may import which.

Importing the package imports nothing heavy; `service.http.server.serve` starts it all.
"""
