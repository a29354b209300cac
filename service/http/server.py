"""`pdimpact serve`: settings, the app with its executor, and uvicorn, in one blocking call.

Order at start-up: the port is bound first (in use: one line, exit 2), uvicorn serves it and the
app's lifespan starts the executor, whose thread
puts back jobs a previous instance left running, warms the Numba cache in a subprocess and then
spawns the workers. So the API answers (and queues jobs) within a second or two even on a fresh
machine where the first compile takes ~10-30 s. On SIGINT/SIGTERM uvicorn stops accepting
requests, the lifespan stops the executor (running jobs go back to the queue) and serve returns.
"""
from __future__ import annotations

import errno
import json
import logging
import socket
import sys
from pathlib import Path

import h11
import uvicorn
from uvicorn.protocols.http.h11_impl import H11Protocol

from ..config import Settings


def bind(host: str, port: int) -> socket.socket:
    """The listening socket, bound before anything starts, so that a port in use is one line and
    exit 2, not a server half up. OSError (with a message naming the flag) when it cannot bind."""
    name = host.strip("[]")
    try:
        family, kind, proto, _, addr = socket.getaddrinfo(name, port, type=socket.SOCK_STREAM,
                                                          flags=socket.AI_PASSIVE)[0]
    except socket.gaierror as e:
        raise OSError(f"host {host!r} cannot be resolved ({e.strerror}): set --host or PDIMPACT_HOST") from None
    sock = socket.socket(family, kind, proto)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # a restart is not refused by TIME_WAIT
    try:
        sock.bind(addr)
    except OSError as e:
        sock.close()
        if e.errno == errno.EADDRINUSE:
            why = f"port {port} on {host} is already in use: choose another with --port or PDIMPACT_PORT"
        elif e.errno == errno.EACCES:
            why = f"port {port} on {host} needs privileges: choose one above 1023 with --port or PDIMPACT_PORT"
        else:
            why = f"cannot listen on {host}:{port} ({e.strerror}): check --host/PDIMPACT_HOST and --port/PDIMPACT_PORT"
        raise OSError(why) from None
    return sock
class ProblemH11Protocol(H11Protocol):
    """uvicorn's h11 protocol whose own 400 (a request h11 cannot parse: bad request line, bad
    header, too large) is problem+json like every other error, not text/plain."""

    def send_400_response(self, msg: str) -> None:
        body = json.dumps({"type": "about:blank", "title": "Bad Request", "status": 400,
                           "detail": msg}).encode()
        event = h11.Response(status_code=400, reason=b"Bad Request", headers=[
            (b"content-type", b"application/problem+json"), (b"content-length", str(len(body)).encode()),
            (b"connection", b"close")])
        for out in (event, h11.Data(data=body), h11.EndOfMessage()):
            self.transport.write(self.conn.send(out))
        self.transport.close()


def serve(host: str | None = None, port: int | None = None, data: str | Path | None = None,
          workers: int | None = None, **overrides) -> int:
    """Run the service until interrupted; returns a process exit code (2 for a bad setting)."""
    try:
        settings = Settings.from_env(host=host, port=port, data=data, workers=workers, **overrides)
    except ValueError as e:
        sys.stderr.write(f"pdimpact serve: {e}\n")
        return 2
    try:
        sock = bind(settings.host, settings.port)
    except OSError as e:
        sys.stderr.write(f"pdimpact serve: {e}\n")
        return 2
    logging.basicConfig(level=settings.log_level.upper(), stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        if settings.data.exists() and not settings.data.is_dir():
            raise NotADirectoryError(0, "a file, not a folder")
        settings.data.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        sock.close()
        sys.stderr.write(f"pdimpact serve: --data {settings.data}: cannot make the folder ({e.strerror or e})\n")
        return 2
    from .app import create_app  # imported here so a bad setting fails before the heavy imports

    app = create_app(settings)
    try:
        app.state.executor.acquire_lock()  # fail with one line, before uvicorn serves the port
    except RuntimeError as e:
        sock.close()
        sys.stderr.write(f"pdimpact serve: {e}\n")
        return 1
    # uvicorn's own X-Forwarded-For handling is off: it trusts 127.0.0.1 by default, so any local
    # client could pick its address; the app applies it for PDIMPACT_FORWARDED_ALLOW_IPS only
    config = uvicorn.Config(app, host=settings.host, port=settings.port, log_level=settings.log_level,
                            access_log=False, timeout_graceful_shutdown=10, lifespan="on",
                            proxy_headers=False, forwarded_allow_ips=[], http=ProblemH11Protocol)
    server = uvicorn.Server(config)
    app.state.server = server  # lets long SSE streams end when shutdown begins
    cores = settings.workers * settings.threads
    if settings.executor == "local":
        runs = f"{settings.workers} worker(s) x {settings.threads} Numba thread(s) ({cores} cores asked for)"
    else:  # the jobs run on the cluster's workers, with their own thread counts
        runs = f"jobs on the Dask cluster at {settings.executor}"
    logging.getLogger("pdimpact.service").info("data %s, %s, http://%s:%d/", settings.data.resolve(), runs,
                                               settings.host, sock.getsockname()[1])
    try:
        server.run(sockets=[sock])
    except KeyboardInterrupt:  # uvicorn re-raises Ctrl+C after its clean shutdown: a normal exit
        return 0
    return 0 if server.started else 1
