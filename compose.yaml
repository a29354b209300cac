# The job service with its jobs run on a Dask cluster: a scheduler and two workers, all from the
# project's image (Dockerfile). Job records and result files stay with the service, in the named
# volume pdimpact-data; the workers send results back through Dask and share no disk with it.
#
#   docker compose up --build                     # http://127.0.0.1:8000/ ; Dask dashboard :8787
#   docker compose up --build --scale worker=4    # more workers, one job each at a time
#
# Details and the executor's behaviour (cancel, progress, a lost worker): docs/dask.md.
name: pdimpact

services:
  pdimpact:
    build: .
    image: pdimpact:0.5.0
    environment:
      PDIMPACT_EXECUTOR: dask://scheduler:8786
      PDIMPACT_DATA: /data
      PDIMPACT_HOST: 0.0.0.0
      # Host headers answered (comma list, no ports); add the names clients use to reach the port
      PDIMPACT_ALLOWED_HOSTS: localhost,127.0.0.1
      # PDIMPACT_TOKEN: set one (8+ characters) before publishing the port beyond loopback
    ports:
      - "127.0.0.1:8000:8000"
    volumes:
      - pdimpact-data:/data
    depends_on:
      - scheduler
    restart: unless-stopped

  scheduler:
    image: pdimpact:0.5.0
    pull_policy: never  # built by the pdimpact service above
    command: ["dask", "scheduler", "--port", "8786", "--dashboard-address", ":8787"]
    ports:
      - "127.0.0.1:8787:8787"  # the Dask dashboard
    restart: unless-stopped
    healthcheck:
      disable: true  # the image's HEALTHCHECK probes the service's /health

  worker:
    image: pdimpact:0.5.0
    pull_policy: never
    command: ["dask", "worker", "tcp://scheduler:8786", "--nworkers", "1", "--nthreads", "1"]
    environment:
      # Numba threads per job on each worker (default: the cores it sees). Two replicas on one
      # host would each take every core: split them (here for a 4-core host), or give each a cpuset.
      PDIMPACT_THREADS: "2"
    deploy:
      replicas: 2
    depends_on:
      - scheduler
    restart: unless-stopped
    healthcheck:
      disable: true

volumes:
  pdimpact-data:
