"""Service settings: flags win over environment variables, which win over defaults.

Every environment variable is documented in docs/service.md. Nothing here imports the engine, so
the module is cheap to load in every process (web, supervisor, workers).
"""
from __future__ import annotations

import importlib.util
import ipaddress
import os
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

ENV_PREFIX = "PDIMPACT_"


def _env(env: Mapping[str, str], name: str, cast, default):
    raw = env.get(ENV_PREFIX + name)
    if raw is None or raw.strip() == "":
        return default
    try:
        return cast(raw)
    except ValueError:
        raise ValueError(f"{ENV_PREFIX}{name}={raw!r}: expected {cast.__name__}") from None


def _bool(raw: str) -> bool:
    v = raw.strip().lower()
    if v in ("1", "true", "yes", "on"):
        return True
    if v in ("0", "false", "no", "off"):
        return False
    raise ValueError(raw)


_bool.__name__ = "a boolean (1/0, true/false)"


def _hosts(raw: str) -> tuple:
    """A comma list of host names (no ports), lower case; `*` alone allows any Host header."""
    return tuple(h.strip().lower() for h in raw.split(",") if h.strip())


_hosts.__name__ = "a comma list of host names"

def _token(raw: str) -> str:
    return raw.strip()


_token.__name__ = "a token"

def ip_list(raw: str) -> tuple:
    """A comma list of IP addresses and networks (CIDR), or `*`; checked in Settings.checked."""
    return tuple(h.strip() for h in raw.split(",") if h.strip())


ip_list.__name__ = "a comma list of IP addresses or networks"

LOOPBACK_HOSTS = ("localhost", "127.0.0.1", "::1")
EXECUTOR_FORMS = "'local' (worker processes of this service) or 'dask://HOST:PORT' (a running Dask scheduler)"


def dask_address(executor: str) -> str | None:
    """`dask://HOST:PORT` -> the scheduler's `tcp://HOST:PORT`; None for `local`; ValueError if neither."""
    from urllib.parse import urlsplit

    if executor == "local":
        return None
    bad = ValueError(f"PDIMPACT_EXECUTOR (--executor) {executor!r}: expected {EXECUTOR_FORMS}")
    parts = urlsplit(executor)
    try:
        port = parts.port
    except ValueError:  # a port that is not a number or out of range
        raise bad from None
    if (parts.scheme != "dask" or not parts.hostname or port is None or port == 0 or parts.path not in ("", "/")
            or parts.query or parts.fragment or parts.username or parts.password):
        raise bad
    host = f"[{parts.hostname}]" if ":" in parts.hostname else parts.hostname
    return f"tcp://{host}:{port}"


MAX_DEFAULT_WORKERS = 4  # beyond this a machine's cores go to threads per worker (memory: ~0.5 GB a worker)


def usable_cores() -> int:
    """Cores this process may run on (a cpuset or taskset counts, not the machine's total)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


@dataclass(frozen=True)
class Settings:
    """Configuration of one service instance (SI units; times in seconds)."""

    data: Path = Path("data")          # data folder: jobs.sqlite and results/
    host: str = "127.0.0.1"            # loopback by default: nothing is exposed unless asked
    port: int = 8000
    # simulation processes (0: accept jobs, run none); from_env's default: one per usable core, at most
    # MAX_DEFAULT_WORKERS. One thread per job by default: a parallel region waits for its slowest
    # thread, and beside other work on the machine one thread is always the slowest (docs/service.md)
    workers: int = 1
    threads: int = 1                   # Numba threads per worker
    max_points: int = 500_000          # points of the model actually run (after symmetry)
    # directed bonds of the model that runs: a job's set-up memory, ~90 bytes each (engine.scene
    # SETUP_BYTES_PER_BOND), ~9 GB at 100 M; 3.6 x fine's 27.5 M, and the 6-layer reference's 81 M passes
    max_bonds: int = 100_000_000
    max_end_time: float = 2e-3         # s of simulated time per job
    # time steps to the cap, ceil(cap / dt): 16 x the most a preset takes at its own cap (standard,
    # 62 k), and standard or fine at the 2 ms cap with the smallest dt accepted (0.05 x the bound,
    # ~1.0e6 and 0.99e6); ~50 min of standard's 43 k points on 2 cores
    max_steps: int = 1_000_000
    # damage snapshots held in a worker, (snapshots + 1 final) x material points x 56 bytes
    # (position, displacement: 3 float64 each; damage: float64): 512 MiB admits standard's 43 k
    # points with 200 snapshots and 18 snapshots at the 500 k-point limit
    max_snapshot_bytes: int = 512 * 1024 * 1024
    max_body_bytes: int = 64 * 1024    # request bodies above this get 413
    lease_s: float = 30.0              # a running job whose lease is older than this is put back
    heartbeat_s: float = 0.5           # worker: lease renewal, progress write, cancel check
    poll_s: float = 0.25               # idle worker: queue poll interval
    reap_s: float = 1.0                # supervisor: dead-worker / expired-lease check interval
    max_attempts: int = 3              # claims before a job whose worker keeps dying is failed
    warm: bool = True                  # run one tiny simulation in a subprocess before workers start
    warm_timeout_s: float = 900.0      # first compile of the kernels takes ~10-30 s on 2 cores
    log_level: str = "info"
    max_queued: int = 100              # queued jobs (ensemble members counted) before POST /jobs gets 429
    max_queued_per_client: int = 20    # the same, per client (remote address)
    token: str | None = field(default=None, repr=False)  # bearer token for POST/DELETE routes; None: open
    allowed_hosts: tuple = ()          # Host headers answered; () = loopback names and the bound host

    @property
    def hosts(self) -> frozenset:
        """Host header names this instance answers to (`*`: any)."""
        if self.allowed_hosts:
            return frozenset(self.allowed_hosts)
        return frozenset((*LOOPBACK_HOSTS, self.host.strip("[]").lower()))
    min_free_bytes: int = 64 * 1024 * 1024  # below this free space in the data folder: 507, no claims
    busy_timeout_s: float = 15.0       # SQLite busy timeout; past it a route answers 503 store-unavailable
    executor: str = "local"            # who runs the jobs: EXECUTOR_FORMS (docs/dask.md)
    # local workers' niceness: 0 by default, the web process's own. A niced worker loses its core to
    # any other process at normal priority (a tiny job took 123-255 s instead of 0.5 s at nice 10
    # on a busy machine); the web process stays responsive through the scheduler's wake-up preference
    worker_nice: int = 0
    # proxies (addresses, CIDR networks, `*`) whose X-Forwarded-For/-Proto are believed; () = none,
    # so no client can pick its own address (and dodge the per-client cap) by sending the header
    forwarded_allow_ips: tuple = ()

    @property
    def dask_address(self) -> str | None:
        """The Dask scheduler's address (tcp://HOST:PORT), None for the local pool."""
        return dask_address(self.executor)

    @property
    def db_path(self) -> Path:
        return self.data / "jobs.sqlite"

    @property
    def results_dir(self) -> Path:
        return self.data / "results"

    def to_dict(self) -> dict:
        d = asdict(self)
        d["data"] = str(self.data)
        d["token"] = "set" if self.token else None  # never the secret itself
        return d

    @classmethod
    def from_env(cls, env: Mapping[str, str] | None = None, **overrides) -> Settings:
        """Settings from PDIMPACT_* variables, then non-None keyword overrides (command-line flags)."""
        env = os.environ if env is None else env
        cores = usable_cores()
        workers = _env(env, "WORKERS", int, min(cores, MAX_DEFAULT_WORKERS))
        if overrides.get("workers") is not None:
            workers = int(overrides.pop("workers"))
        # workers x threads should fit the cores: each worker gets an equal share by default
        threads = _env(env, "THREADS", int, max(1, cores // max(1, workers)))
        s = cls(
            data=Path(_env(env, "DATA", str, "data")),
            host=_env(env, "HOST", str, "127.0.0.1"),
            port=_env(env, "PORT", int, 8000),
            workers=workers,
            threads=threads,
            max_points=_env(env, "MAX_POINTS", int, cls.max_points),
            max_bonds=_env(env, "MAX_BONDS", int, cls.max_bonds),
            max_end_time=_env(env, "MAX_END_TIME", float, cls.max_end_time),
            max_steps=_env(env, "MAX_STEPS", int, cls.max_steps),
            max_snapshot_bytes=_env(env, "MAX_SNAPSHOT_BYTES", int, cls.max_snapshot_bytes),
            max_body_bytes=_env(env, "MAX_BODY_BYTES", int, cls.max_body_bytes),
            lease_s=_env(env, "LEASE_S", float, cls.lease_s),
            heartbeat_s=_env(env, "HEARTBEAT_S", float, cls.heartbeat_s),
            poll_s=_env(env, "POLL_S", float, cls.poll_s),
            reap_s=_env(env, "REAP_S", float, cls.reap_s),
            max_attempts=_env(env, "MAX_ATTEMPTS", int, cls.max_attempts),
            warm=_env(env, "WARM", _bool, True),
            warm_timeout_s=_env(env, "WARM_TIMEOUT_S", float, cls.warm_timeout_s),
            log_level=_env(env, "LOG_LEVEL", str, "info"),
            max_queued=_env(env, "MAX_QUEUED", int, cls.max_queued),
            max_queued_per_client=_env(env, "MAX_QUEUED_PER_CLIENT", int, cls.max_queued_per_client),
            token=_env(env, "TOKEN", _token, None),
            allowed_hosts=_env(env, "ALLOWED_HOSTS", _hosts, ()),
            min_free_bytes=_env(env, "MIN_FREE_BYTES", int, cls.min_free_bytes),
            busy_timeout_s=_env(env, "BUSY_TIMEOUT_S", float, cls.busy_timeout_s),
            executor=_env(env, "EXECUTOR", _token, cls.executor),
            worker_nice=_env(env, "WORKER_NICE", int, cls.worker_nice),
            forwarded_allow_ips=_env(env, "FORWARDED_ALLOW_IPS", ip_list, ()),
        )
        given = {k: v for k, v in overrides.items() if v is not None}
        if "data" in given:
            given["data"] = Path(given["data"])
        s = replace(s, **given)
        # absolute, so result paths stored in the database survive a restart from another folder
        return replace(s, data=s.data.expanduser().resolve()).checked()

    def checked(self) -> Settings:
        """Raise ValueError naming the setting when a value cannot work."""
        problems = []
        if not (0 <= self.port <= 65535):
            problems.append(f"port {self.port} is not in 0..65535")
        if self.workers < 0:
            problems.append(f"workers {self.workers} must be >= 0")
        if self.threads < 1:
            problems.append(f"threads {self.threads} must be >= 1")
        if self.heartbeat_s <= 0 or self.lease_s <= 2 * self.heartbeat_s:
            problems.append(f"lease_s ({self.lease_s}) must exceed 2 x heartbeat_s ({self.heartbeat_s}) > 0")
        if self.max_attempts < 1:
            problems.append(f"max_attempts {self.max_attempts} must be >= 1")
        if (self.max_points < 1 or self.max_bonds < 1 or self.max_end_time <= 0 or self.max_steps < 1
                or self.max_snapshot_bytes < 1 or self.max_body_bytes < 1024):
            problems.append("max_points, max_bonds, max_end_time, max_steps, max_snapshot_bytes must be > 0 "
                            "and max_body_bytes >= 1024")
        if self.max_queued < 1 or self.max_queued_per_client < 1:
            problems.append(f"max_queued ({self.max_queued}) and max_queued_per_client "
                            f"({self.max_queued_per_client}) must be >= 1")
        if self.token is not None and (len(self.token) < 8 or not self.token.isascii()
                                       or not self.token.isprintable() or " " in self.token):
            problems.append("token must be at least 8 printable ASCII characters without spaces")
        if not (0 <= self.worker_nice <= 19):
            problems.append(f"worker_nice {self.worker_nice} must be in 0..19 (0: the web process's priority)")
        if self.min_free_bytes < 0 or self.busy_timeout_s <= 0:
            problems.append("min_free_bytes must be >= 0 and busy_timeout_s > 0")
        for ip in self.forwarded_allow_ips:
            if ip != "*":
                try:
                    ipaddress.ip_network(ip, strict=False)
                except ValueError:
                    problems.append(f"PDIMPACT_FORWARDED_ALLOW_IPS (--forwarded-allow-ips): {ip!r} is not an IP "
                                    f"address or network (e.g. 10.0.0.5, 10.0.0.0/8, ::1, or * for any)")
        try:
            if dask_address(self.executor) is not None and importlib.util.find_spec("distributed") is None:
                problems.append(f"PDIMPACT_EXECUTOR (--executor) {self.executor!r} needs Dask distributed: "
                                f"pip install 'pdimpact[dask]'")
        except ValueError as e:
            problems.append(str(e))
        if problems:
            raise ValueError("; ".join(problems))
        return self
