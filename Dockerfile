# syntax=docker/dockerfile:1
# pdimpact image: the job service (CMD) and, with `dask scheduler` / `dask worker` as the command,
# the Dask cluster it can send jobs to (compose.yaml). The project is installed from its wheel with
# the versions of constraints.txt (CPython 3.11, the version the tests passed with).
#
#   docker build -t pdimpact .
#   docker run --rm -p 127.0.0.1:8000:8000 -v pdimpact-data:/data pdimpact
#
# Configuration: PDIMPACT_* variables (docs/service.md). The image listens on all interfaces
# (PDIMPACT_HOST=0.0.0.0); the Host headers it answers are localhost, 127.0.0.1, ::1 and 0.0.0.0
# unless PDIMPACT_ALLOWED_HOSTS names others (a comma list, e.g. lab.example,10.0.0.5: it replaces
# the default, and the health check below sends its first name). Set PDIMPACT_TOKEN before exposing
# the port beyond this machine. PDIMPACT_EXECUTOR=dask://HOST:PORT runs the jobs on a Dask cluster.

# -- build: the wheel, with the pinned setuptools -------------------------------------------------
FROM python:3.11.7-slim-bookworm AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
COPY constraints.txt ./
RUN pip install --no-cache-dir -c constraints.txt setuptools
COPY pyproject.toml README.md LICENSE ./
COPY engine ./engine
COPY service ./service
COPY static ./static
COPY pdimpact ./pdimpact
RUN pip wheel --no-cache-dir --no-deps --no-build-isolation -w /wheels .

# -- run: the wheel and its dependencies, a warm Numba cache, a user of its own (pdimpact, 10001) ----
FROM python:3.11.7-slim-bookworm
# dask: the service's Dask executor and the image the Dask workers run; "" for the local pool only
ARG EXTRAS=dask
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    NUMBA_CACHE_DIR=/opt/pdimpact/numba-cache \
    PDIMPACT_DATA=/data \
    PDIMPACT_HOST=0.0.0.0 \
    PDIMPACT_PORT=8000
RUN useradd --system --uid 10001 --user-group --create-home --home-dir /home/pdimpact pdimpact \
 && mkdir -p /data "$NUMBA_CACHE_DIR" \
 && chown pdimpact:pdimpact /data "$NUMBA_CACHE_DIR"
COPY constraints.txt /tmp/constraints.txt
COPY --from=build /wheels /tmp/wheels
RUN set -- /tmp/wheels/pdimpact-*.whl \
 && pip install --no-cache-dir -c /tmp/constraints.txt "$1${EXTRAS:+[$EXTRAS]}" \
 && rm -r /tmp/constraints.txt /tmp/wheels
USER 10001:10001
WORKDIR /home/pdimpact
# compile every kernel once into NUMBA_CACHE_DIR, so that workers start in about a second. Numba's
# cache is specific to the CPU it was compiled for: on a host whose CPU differs from the build
# host's, the service's own start-up warm-up compiles again (~30 s on 2 cores) and caches that too.
RUN python -m service.execution.warm
VOLUME ["/data"]
EXPOSE 8000
# /health answers 200 while the service runs (`status` says ok or degraded, with the causes)
HEALTHCHECK --interval=30s --timeout=5s --start-period=120s --retries=3 \
    CMD ["python", "-c", "import os, urllib.request as u; h = (os.environ.get('PDIMPACT_ALLOWED_HOSTS') or 'localhost').split(',')[0].strip(); h = 'localhost' if h in ('', '*') else h; u.urlopen(u.Request('http://127.0.0.1:' + os.environ.get('PDIMPACT_PORT', '8000') + '/health', headers={'Host': h}), timeout=4)"]
CMD ["pdimpact", "serve"]
