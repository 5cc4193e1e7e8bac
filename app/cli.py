"""The `overseer` command: the trainer's commands plus the web app's `serve`, `worker`, `replay`."""

from __future__ import annotations

import argparse
import atexit
import contextlib
import csv
import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import NoReturn

from pydantic import ValidationError

from app.errors import AppError
from app.settings import Settings
from trainer.cli import add_commands
from trainer.errors import EXIT_USAGE, OverseerError


def _settings(args: argparse.Namespace) -> Settings:
    overrides = {k: getattr(args, k) for k in ("host", "port") if getattr(args, k, None)}
    return Settings(**overrides)


DEFAULT_WORKERS = 2
"""A worker drives one run from its start to its end (1200 episodes): with one, a second run
waited all that time with no word why."""
WORKER_NICE = 10
"""Workers train at a lower CPU priority than the server, so the pages a person waits on come
first (issue 15 measured a p99 round trip of 765 ms beside 4 busy workers on 2 cores)."""


def _positive(text: str) -> int:
    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number of workers >= 1")
    return int(text)


class WorkerPool:
    """N worker processes, each restarted when it dies (its run resumes from the store), each
    ending when this process ends, however it went (even kill -9)."""

    def __init__(self, settings: Settings, size: int) -> None:
        self.settings, self.size = settings, size
        self.workers: list[subprocess.Popen] = []
        self.stopping = threading.Event()
        self.asked_at = 0.0

    def _start_one(self) -> subprocess.Popen:
        from app.live.renderer import headless_env  # stdlib only: no web stack

        # Headless: an env's pygame in a worker must not look for a display (or log, 549 times,
        # that XDG_RUNTIME_DIR is invalid).
        env = {**headless_env(), "OVERSEER_DATABASE_URL": self.settings.database_url}
        command = [sys.executable, "-m", "app.cli", "worker", "--no-migrate",
                   "--parent", str(os.getpid())]  # fmt: skip
        return subprocess.Popen(command, env=env)

    def start(self) -> WorkerPool:
        self.workers = [self._start_one() for _ in range(self.size)]
        threading.Thread(target=self._supervise, daemon=True, name="worker-pool").start()
        return self

    def _supervise(self) -> None:
        while not self.stopping.wait(1.0):
            for i, worker in enumerate(self.workers):
                if worker.poll() is not None and not self.stopping.is_set():
                    print(f"overseer: worker exited ({worker.returncode}); restarting",
                          file=sys.stderr)  # fmt: skip
                    self.workers[i] = self._start_one()

    def ask_to_stop(self) -> None:
        """Sends every worker SIGTERM once (each hands its run back at its next safe point; a
        second signal would end it at once, wherever it is)."""
        if self.stopping.is_set():
            return
        self.asked_at = time.monotonic()
        self.stopping.set()
        for worker in self.workers:
            with contextlib.suppress(ProcessLookupError):
                worker.send_signal(signal.SIGTERM)

    def stop(self, grace_s: float = 10.0) -> None:
        """Asks every worker to stop and kills those still going `grace_s` after it first asked."""
        self.ask_to_stop()
        deadline = self.asked_at + grace_s
        for worker in self.workers:
            try:
                worker.wait(timeout=max(deadline - time.monotonic(), 0.0))
            except subprocess.TimeoutExpired:
                worker.kill()


def _exit_now() -> NoReturn:
    """Exits 0 once the exit handlers ran and the output is flushed, skipping the interpreter's
    teardown of its modules and heap: with everything handed back there is nothing left for it
    to do, and on a loaded 2-core machine it took 2 s in a worker and 4 s in `serve`, of the 5 s
    `serve` has to stop in after SIGTERM."""
    atexit._run_exitfuncs()
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


def _exit_with_parent(parent: int) -> None:
    """Ends this worker when `overseer serve` is gone, however it went (even kill -9)."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(0)

    threading.Thread(target=watch, daemon=True, name="parent-watch").start()


STOP_WITHIN_S = 4.0
"""From SIGTERM to the end of `serve`: its streams end at once, its workers hand their runs back
(a worker busy fitting a model past this is killed; its run then waits out its lease)."""


def _web_server(app: object, settings: Settings, pool: WorkerPool):  # noqa: ANN202 - uvicorn's
    """uvicorn's server for `app`, which on SIGTERM or Ctrl-C ends every open stream at once and
    asks the workers to stop, and then returns (where plain uvicorn re-raises the signal, which
    ended `serve` before its workers had handed their runs back)."""
    import uvicorn

    from app.live import fanout

    class Server(uvicorn.Server):
        def handle_exit(self, sig: int, frame: object) -> None:
            if self.should_exit:
                self.force_exit = True  # a second signal: stop waiting for anything
            self.should_exit = True
            pool.ask_to_stop()
            loop = getattr(self, "loop", None)
            if loop is not None:
                loop.call_soon_threadsafe(lambda: loop.create_task(fanout.close_all()))

        async def serve(self, sockets=None) -> None:  # noqa: ANN001 - uvicorn's signature
            import asyncio

            self.loop = asyncio.get_running_loop()
            await super().serve(sockets)

    config = uvicorn.Config(
        app, host=settings.host, port=settings.port, log_level="warning",
        timeout_graceful_shutdown=2,  # a response still going after the streams ended
        **settings.uvicorn_options(),  # type: ignore[arg-type]
    )  # fmt: skip
    return Server(config)


def _serve(args: argparse.Namespace) -> int:
    # Lazy: the web stack (SQLAlchemy, FastAPI) adds seconds to every `overseer` command's start.
    from app.core.db import upgrade_database
    from app.main import create_app

    settings = _settings(args)
    generated = settings.token is None
    settings = settings.with_token()
    upgrade_database(settings.database_url)
    pool = WorkerPool(settings, 0 if args.no_worker else args.workers).start()
    shown_host = "127.0.0.1" if settings.host in ("0.0.0.0", "::") else settings.host
    url = f"http://{shown_host}:{settings.port}"
    print(f"Overseer is running: open {url}/runs", flush=True)
    if generated:
        print(f"    sign in with this link: {url}/signin?token={settings.token}", flush=True)
    else:
        print("    sign in with your OVERSEER_TOKEN", flush=True)
    app = create_app(settings)
    app.state.renderer.warm()  # the first frame need not wait for a render process's imports
    try:
        _web_server(app, settings, pool).run()
    finally:
        pool.stop(grace_s=STOP_WITHIN_S)
    _exit_now()


def _worker(args: argparse.Namespace) -> int:
    # Lazy: the web stack (SQLAlchemy, FastAPI) adds seconds to every `overseer` command's start.
    from app.core.db import upgrade_database
    from app.worker.loop import run_worker

    settings = Settings()
    os.nice(WORKER_NICE)  # the pages a person waits on come first
    if args.parent:
        _exit_with_parent(args.parent)
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the parent, which stops us
    if not args.no_migrate:
        upgrade_database(settings.database_url)
    stop = _stop_on_signals(signal.SIGTERM) if args.parent else _stop_on_signals()
    if args.concurrency == 1:
        run_worker(settings, stop)
        if args.parent:
            _exit_now()
        return 0
    pool = WorkerPool(settings, args.concurrency).start()
    try:
        stop.wait()
    finally:
        pool.stop()
    return 0


def _stop_on_signals(*signums: int) -> threading.Event:
    """SIGTERM or Ctrl-C (or `signums`) sets the returned event: a worker then stops mid-run at
    its next safe point (within a step, or 0.1 s of waiting for a person; a model fit finishes
    first) and its run goes back to the queue at once, to be resumed elsewhere. A second signal
    exits at once, wherever the worker is (the run may then wait out its lease)."""
    stop = threading.Event()

    def handle(signum: int, _frame: object) -> None:
        if stop.is_set():
            sys.exit(128 + signum)
        # Set from a thread: the main thread may be inside stop.wait() holding the event's lock.
        threading.Thread(target=stop.set, name="stop").start()

    for signum in signums or (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, handle)
    return stop


def _check_database(args: argparse.Namespace) -> int:
    """A container's healthcheck: the database answers, at the newest migration."""
    # Lazy: the web stack (SQLAlchemy, FastAPI) adds seconds to every `overseer` command's start.
    from app.core.db import schema_is_current

    if not schema_is_current(Settings().database_url):
        print("overseer: the database schema is not current", file=sys.stderr)
        return 1
    return 0


def _add_overseer(args: argparse.Namespace) -> int:
    # Lazy: the web stack (SQLAlchemy, FastAPI) adds seconds to every `overseer` command's start.
    from app.core.db import upgrade_database
    from app.services.accounts import add_overseer

    settings = Settings()
    upgrade_database(settings.database_url)
    token = add_overseer(settings.database_url, args.name, args.role)
    print(f"{args.role} {args.name} added; their token (shown only now, stored hashed):")
    print(token)
    return 0


def _list_overseers(args: argparse.Namespace) -> int:
    # Lazy: the web stack (SQLAlchemy, FastAPI) adds seconds to every `overseer` command's start.
    from app.core.db import read_session
    from app.services.accounts import list_overseers

    with read_session(Settings().database_url) as session:
        rows = list_overseers(session)
    print(f"{'name':<24} {'role':<9} {'added':<20} revoked")
    for row in rows:
        revoked = row.revoked_at.strftime("%Y-%m-%d %H:%M") if row.revoked_at else "-"
        print(f"{row.name:<24} {row.role:<9} {row.created_at:%Y-%m-%d %H:%M}     {revoked}")
    return 0


def _revoke_overseer(args: argparse.Namespace) -> int:
    # Lazy: the web stack (SQLAlchemy, FastAPI) adds seconds to every `overseer` command's start.
    from app.services.accounts import revoke_overseer

    revoke_overseer(Settings().database_url, args.name)
    print(f"{args.name} revoked: their token and sessions no longer work (their labels stay)")
    return 0


def _replay(args: argparse.Namespace) -> int:
    # Lazy: the web stack (SQLAlchemy, FastAPI) adds seconds to every `overseer` command's start.
    from app.worker.replay import replay

    started = time.perf_counter()
    given = replay(args.url, args.token, args.run)
    print(f"replay: {given} decisions on run {args.run} in {time.perf_counter() - started:.1f} s")
    return 0


def _export(args: argparse.Namespace) -> int:
    """A run's executed episodes as a Minari dataset, from the database or a run folder."""
    from trainer.export import executed_episodes, read_decisions, write_minari

    if args.out is not None:
        from trainer.settings import RunConfig

        config = RunConfig.from_dict(json.loads((args.out / "config.json").read_text()))
        spec = config.spec()
        decisions = read_decisions(args.out)
        with (args.out / "metrics.csv").open() as f:
            episodes = [int(row["episode"]) for row in csv.DictReader(f)]
        algorithm = f"overseer {config.condition}"
    else:
        from app.core.db import read_session
        from app.services.external import run_decisions
        from app.services.runs import run_spec

        with read_session(Settings().database_url) as session:
            run, decisions, episodes = run_decisions(session, args.run)
            spec = run_spec(run)
            algorithm = f"overseer {run.condition}"
    dataset = write_minari(args.minari, spec, executed_episodes(decisions, episodes), algorithm)
    print(f"wrote Minari dataset {args.minari}: {dataset.total_episodes} episodes, "
          f"{dataset.total_steps} steps")  # fmt: skip
    return 0


def add_app_commands(sub: argparse._SubParsersAction) -> None:
    serve = sub.add_parser(
        "serve", help="start the web app and its workers", description="Serves the web app."
    )
    serve.add_argument("--host", help="bind address (default 127.0.0.1, or OVERSEER_HOST)")
    serve.add_argument("--port", type=int, help="port (default 8000, or OVERSEER_PORT)")
    serve.add_argument(
        "--workers", type=_positive, default=DEFAULT_WORKERS, metavar="N",
        help=f"worker processes, each driving one run at a time (default {DEFAULT_WORKERS}: a "
        "second run does not wait for the whole first)",
    )  # fmt: skip
    serve.add_argument(
        "--no-worker", action="store_true", help="the web app alone (run `overseer worker` apart)"
    )
    serve.set_defaults(handler=_serve)

    worker = sub.add_parser("worker", help="start a worker alone (claims queued runs)")
    worker.add_argument(
        "--concurrency", type=_positive, default=1, metavar="N",
        help="drive N runs at once, in N worker processes (default 1)",
    )  # fmt: skip
    worker.add_argument(
        "--no-migrate", action="store_true",
        help="do not bring the database schema up to date first (the web app does it)",
    )  # fmt: skip
    worker.add_argument("--parent", type=int, help=argparse.SUPPRESS)
    worker.set_defaults(handler=_worker)

    check = sub.add_parser(
        "check-database", help="exit 0 when the database answers and its schema is current"
    )
    check.set_defaults(handler=_check_database)

    add = sub.add_parser(
        "add-overseer", help="make an overseer account and print its token (shown once)"
    )
    add.add_argument("name", help="the person's name, as shown beside each label they give")
    add.add_argument(
        "--role", choices=("overseer", "admin"), default="overseer",
        help="overseer: decides; admin: also starts and cancels runs and manages overseers",
    )  # fmt: skip
    add.set_defaults(handler=_add_overseer)
    listing = sub.add_parser("list-overseers", help="the overseer accounts")
    listing.set_defaults(handler=_list_overseers)
    revoke = sub.add_parser("revoke-overseer", help="end an account's access (its labels stay)")
    revoke.add_argument("name")
    revoke.set_defaults(handler=_revoke_overseer)

    replay = sub.add_parser(
        "replay",
        help="the scripted human: answer a run's proposals with the oracle over HTTP",
    )
    replay.add_argument("--url", required=True, help="server base URL, e.g. http://127.0.0.1:8000")
    replay.add_argument(
        "--token",
        default=os.environ.get("OVERSEER_TOKEN"),
        help="your overseer token (its owner's name goes on each decision)",
    )
    replay.add_argument("--run", type=int, required=True, help="run id")
    replay.set_defaults(handler=_replay)

    export = sub.add_parser(
        "export", help="write a run's executed episodes as a Minari dataset (with its decisions)"
    )
    source = export.add_mutually_exclusive_group(required=True)
    source.add_argument("--run", type=int, help="a run in the database (OVERSEER_DATABASE_URL)")
    source.add_argument(
        "--out", type=Path, help="a headless run's folder (written by `overseer run --decisions`)"
    )
    export.add_argument(
        "--minari", required=True, metavar="DATASET_ID", help="e.g. overseer/lake-v0"
    )
    export.set_defaults(handler=_export)


def _reproduce_on_fleet(args: argparse.Namespace) -> int:
    """`overseer reproduce --database URL`: the runs go to the fleet's queue, not a local pool."""
    # Lazy: the web stack (SQLAlchemy, FastAPI) adds seconds to every `overseer` command's start.
    from app.core.db import upgrade_database
    from app.services.sweeps import reproduce_on_fleet
    from trainer.cli.reproduce import reproduce_config

    upgrade_database(args.database)
    command = " ".join(["overseer", *args.argv])
    timing = reproduce_on_fleet(
        args.database, reproduce_config(args), progress=not args.quiet, command=command
    )
    print(
        f"sweep {timing['sweep']}: {timing['planned_runs']} run(s) ({timing['enqueued']} enqueued "
        f"now, {timing['reused']} from before) in {timing['wall_seconds']} s; report: "
        f"{Path(args.out) / 'REPORT.md'}",
        file=sys.stderr,
    )
    return 0


def add_fleet_option(reproduce: argparse.ArgumentParser) -> None:
    """Gives `overseer reproduce` its `--database URL` (the trainer knows no database)."""
    reproduce.add_argument(
        "--database", metavar="URL",
        help="enqueue the runs (the oracle as the person) in this database instead of a local "
        "pool: every `overseer worker` on it runs them; the same command again resumes "
        "(--workers is then the fleet's business)",
    )  # fmt: skip
    local = reproduce.get_default("handler")

    def handler(args: argparse.Namespace) -> int:
        return _reproduce_on_fleet(args) if args.database else local(args)

    reproduce.set_defaults(handler=handler)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="overseer", description="Safe RL under human oversight: train, serve, oversee."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    add_commands(sub)
    add_fleet_option(sub.choices["reproduce"])
    add_app_commands(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    for noisy in ("httpx", "alembic"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # as typed, for the records
    if args.command == "replay" and not args.token:
        parser.error("replay needs --token (or OVERSEER_TOKEN)")
    try:
        return int(args.handler(args) or 0)
    except (OverseerError, AppError) as exc:
        print(f"overseer: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except ValidationError as exc:  # an OVERSEER_* setting out of range: say which, in a line
        print(f"overseer: error: {_settings_error(exc)}", file=sys.stderr)
        return EXIT_USAGE


def _settings_error(exc: ValidationError) -> str:
    """A settings error in one line: the variable and what is wrong with it."""
    said = []
    for error in exc.errors():
        message = error["msg"].removeprefix("Value error, ")
        name = "OVERSEER_" + "_".join(str(part) for part in error["loc"]).upper()
        said.append(message if message.startswith(name) else f"{name}: {message}")
    return "; ".join(said)


if __name__ == "__main__":
    sys.exit(main())
