"""The web app's settings: one class, read from `OVERSEER_*` environment variables."""

from __future__ import annotations

import secrets
from functools import lru_cache
from typing import Annotated

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

MIN_TOKEN_LENGTH = 16


class Settings(BaseSettings):
    """Everything the server, the worker and the CLI read from the environment."""

    model_config = SettingsConfigDict(env_prefix="OVERSEER_", extra="ignore")

    database_url: str = "sqlite:///overseer.sqlite"
    """SQLAlchemy URL; the embedded SQLite file is the default."""
    token: str | None = None
    """The admin's token; when unset, `overseer serve` generates one and prints a sign-in link.
    Everyone else signs in with their own (`overseer add-overseer NAME`)."""
    host: str = "127.0.0.1"
    """Bind address; loopback unless told otherwise."""
    port: int = Field(8000, ge=1, le=65535)
    worker_poll_s: float = Field(0.005, gt=0)
    """How often a waiting worker looks for a person's decision."""
    idle_poll_s: float = Field(0.5, gt=0)
    """How often an idle worker looks for a queued run."""
    heartbeat_s: float = Field(2.0, gt=0)
    """How often a busy worker renews its lease on its run (each of its writes renews it too)."""
    lease_s: float = Field(15.0, gt=0)
    """How long a worker's hold on a run lasts past its last renewal: a run whose worker has not
    renewed for this long (killed, or cut off from the database) is taken over by another."""
    tensorboard_dir: str = ""
    """A folder on the worker's host for TensorBoard event files of the runs it drives, one
    subfolder per run (`run-<id>`), with the keys `overseer run --tensorboard` logs per episode;
    empty: none. A resumed run logs its episodes again from the first, and TensorBoard shows the
    newest."""
    session_ttl_s: float = Field(12 * 3600, gt=0)
    """A browser session ends on the server this long after sign-in."""
    signin_limit: int = Field(10, ge=1)
    """Wrong tokens (sign-in form or API) allowed per client address per minute; a right token
    always passes."""
    trusted_proxies: Annotated[list[str], NoDecode] = []
    """Addresses of reverse proxies whose `X-Forwarded-For` / `X-Forwarded-Proto` are believed,
    as a comma list (`OVERSEER_TRUSTED_PROXIES=10.0.0.2`); none by default, so no client can
    name its own address (uvicorn believed any header from 127.0.0.1: 30 spoofed sign-ins
    never met the limit, and a locked-out address got in)."""
    secure_cookies: bool = False
    """Mark the session cookie `Secure` whatever the request's scheme: set it when a TLS proxy
    on another host serves the app (the app sees plain HTTP)."""
    keep_alive_s: float = Field(5.0, gt=0)
    """How long an idle connection stays open (50 idle connections once stayed 70 s)."""
    header_timeout_s: float = Field(10.0, gt=0)
    """Seconds a connection may take to send a whole request head (request line and headers),
    counted from its opening or from its previous response; past it, it is closed (50 idle and
    50 half-sent connections once stayed open 70 s+; `app.core.http`)."""
    max_connections: int = Field(1000, ge=1)
    """Connections and requests served at once; past it, 503 (uvicorn's `limit_concurrency`)."""
    stream_interval_s: float = Field(0.03, gt=0)
    """How often the live stream looks for a new frame (caps the page at about 1/interval fps)."""
    decision_dwell_ms: int = Field(250, ge=0, le=5000)
    """How long a waiting proposal's frame must have been on screen, loaded, before the run page
    takes a decision on it (its buttons and keys wake then); the server refuses a page's decision
    sent sooner after it served the proposal (409). 250 ms: no one sees, judges and presses in
    less (a visual choice takes a person >= ~300 ms), and a press that fast after a swap was
    meant for the frame before; the page ignores key repeats, so the dwell need not outlast a
    held key's repeat delay (250-600 ms). The JSON API's Bearer clients (scripts) are not held
    to it."""
    env_modules: Annotated[list[str], NoDecode] = ["minigrid"]
    """Top-level packages whose envs (`module:Id`) and catastrophe rules (`module:function`) a
    run may name, as a comma list (`OVERSEER_ENV_MODULES=minigrid,my_envs`); built-in worlds and
    ids in Gymnasium's registry are always allowed. Naming a module imports it, and importing
    runs its code: `venv.__main__` built a virtualenv, `os:system` as a rule ran every step."""
    probe_timeout_s: float = Field(20.0, gt=0)
    """Wall-clock seconds a new run's env may take to build and probe, in a child process (a
    human-rendered FrozenLake held a request thread 85 s)."""
    probe_memory_mb: int = Field(2048, ge=64)
    """Megabytes of address space a new run's env may add while it is built and probed."""

    env_max_cells: int = Field(4096, ge=1)
    """The most cells a new run's grid env may have (64 x 64): a frame's cost grows with them (a
    Minigrid of size 400, 160 000 cells, took 22.7 s and 1.7 GB to draw one frame)."""
    env_max_search: int = Field(1_000_000, ge=1)
    """The most states x steps a new run's table env's best return may sweep (about a second): a
    250 x 250 FrozenLake (62 500 states x 100 steps) took 27 s each first page view."""
    best_return_timeout_s: float = Field(60.0, gt=0)
    """Wall-clock seconds the search for a run's best return (the reward chart's top) may take,
    in a child process under `probe_memory_mb`; past it the page says "too large to compute"
    (gridworld at 100 000 steps would take hours; three page views of a 250 x 250 FrozenLake held
    the web process 81 s)."""
    render_processes: int = Field(2, ge=1, le=16)
    """Processes that draw frames for the web server, one frame at a time each (pygame is not
    thread-safe: six FrozenLake frames at once failed in the web process's threads)."""
    render_timeout_s: float = Field(10.0, gt=0)
    """Wall-clock seconds one frame may take to draw; a slower one is a 503 and its render
    process is replaced (a Minigrid of size 400 took 22.7 s a frame)."""
    render_memory_mb: int = Field(1024, ge=64)
    """Megabytes of address space a render process may add past its imports (the same Minigrid
    grew the web process by 1.7 GB)."""
    export_memory_mb: int = Field(512, ge=64)
    """Megabytes of address space a `labels.csv` export's process may add past its imports (it
    writes in pieces and needs some 90 MB: a limit stops one that would grow with the run, as
    the export built in memory did, 389 -> 3 350 MB for a million labels)."""

    @field_validator("token")
    @classmethod
    def _token_long_enough(cls, value: str | None) -> str | None:
        if value is not None and len(value) < MIN_TOKEN_LENGTH:
            raise ValueError(
                f"OVERSEER_TOKEN must be at least {MIN_TOKEN_LENGTH} characters; "
                "unset it to have one generated"
            )
        return value

    @field_validator("env_modules", "trusted_proxies", mode="before")
    @classmethod
    def _comma_list(cls, value: object) -> object:
        if isinstance(value, str):
            return [name.strip() for name in value.split(",") if name.strip()]
        return value

    def uvicorn_options(self) -> dict[str, object]:
        """What `overseer serve` tells uvicorn beyond host and port: which proxies' forwarded
        headers to believe, and the bounds on idle and concurrent connections and on headers
        (the header-read timeout is our protocol's, `app.core.http`)."""
        from app.core.http import head_timeout_protocol  # the web stack: only `serve` needs it

        return {
            "http": head_timeout_protocol(self.header_timeout_s),
            "proxy_headers": bool(self.trusted_proxies),
            "forwarded_allow_ips": self.trusted_proxies or None,
            "timeout_keep_alive": self.keep_alive_s,
            "limit_concurrency": self.max_connections,
            "h11_max_incomplete_event_size": 16 * 1024,
        }

    def with_token(self) -> Settings:
        """These settings with a token, generated when none was given."""
        if self.token is not None:
            return self
        return self.model_copy(update={"token": secrets.token_urlsafe(24)})


@lru_cache
def get_settings() -> Settings:
    return Settings()
