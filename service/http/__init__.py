"""The web process: the FastAPI app, its routes and middlewares, and the server that runs it.

Nothing below this folder imports it: workers (service.execution) run without any web framework.
"""
