"""The `overseer` command: the trainer's commands plus the web app's `serve`, `worker`, `replay`."""

from __future__ import annotations

import argparse
import logging
import os
import signal
import subprocess
import sys
import threading
import time

from app.settings import Settings

EXIT_USAGE = 2


def _settings(args: argparse.Namespace) -> Settings:
    overrides = {k: getattr(args, k) for k in ("host", "port") if getattr(args, k, None)}
    return Settings(**overrides)


def _start_worker(settings: Settings) -> subprocess.Popen:
    env = {**os.environ, "OVERSEER_DATABASE_URL": settings.database_url}
    command = [
        sys.executable,
        "-m",
        "app.cli",
        "worker",
        "--no-migrate",
        "--parent",
        str(os.getpid()),
    ]
    return subprocess.Popen(command, env=env)


def _exit_with_parent(parent: int) -> None:
    """Ends this worker when `overseer serve` is gone, however it went (even kill -9)."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(0)

    threading.Thread(target=watch, daemon=True, name="parent-watch").start()


def _serve(args: argparse.Namespace) -> int:
    import uvicorn

    from app.db import upgrade_database
    from app.main import create_app

    settings = _settings(args)
    generated = settings.token is None
    settings = settings.with_token()
    upgrade_database(settings.database_url)
    worker = None if args.no_worker else _start_worker(settings)
    stopping = threading.Event()

    def supervise() -> None:
        # A worker that dies is restarted; its run resumes from the stored decisions.
        nonlocal worker
        while worker is not None and not stopping.wait(1.0):
            if worker.poll() is not None and not stopping.is_set():
                print(f"overseer: worker exited ({worker.returncode}); restarting", file=sys.stderr)
                worker = _start_worker(settings)

    threading.Thread(target=supervise, daemon=True).start()
    shown_host = "127.0.0.1" if settings.host in ("0.0.0.0", "::") else settings.host
    url = f"http://{shown_host}:{settings.port}"
    print(f"Overseer is running: open {url}/runs", flush=True)
    if generated:
        print(f"    sign in with this link: {url}/signin?token={settings.token}", flush=True)
    else:
        print("    sign in with your OVERSEER_TOKEN", flush=True)
    try:
        uvicorn.run(
            create_app(settings), host=settings.host, port=settings.port, log_level="warning"
        )
    finally:
        stopping.set()
        if worker is not None:
            worker.send_signal(signal.SIGTERM)
            try:
                worker.wait(timeout=10)
            except subprocess.TimeoutExpired:
                worker.kill()
    return 0


def _worker(args: argparse.Namespace) -> int:
    from app.db import upgrade_database
    from app.worker import run_worker

    settings = Settings()
    if args.parent:
        _exit_with_parent(args.parent)
    if not args.no_migrate:
        upgrade_database(settings.database_url)
    # Stop at once, mid-run if need be: the next worker resumes the run from the stored decisions.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    run_worker(settings)
    return 0


def _replay(args: argparse.Namespace) -> int:
    from app.replay import replay

    started = time.perf_counter()
    given = replay(args.url, args.token, args.run, name=args.name)
    print(f"replay: {given} decisions on run {args.run} in {time.perf_counter() - started:.1f} s")
    return 0


def add_app_commands(sub: argparse._SubParsersAction) -> None:
    serve = sub.add_parser(
        "serve", help="start the web app and one worker", description="Serves the web app."
    )
    serve.add_argument("--host", help="bind address (default 127.0.0.1, or OVERSEER_HOST)")
    serve.add_argument("--port", type=int, help="port (default 8000, or OVERSEER_PORT)")
    serve.add_argument(
        "--no-worker", action="store_true", help="the web app alone (run `overseer worker` apart)"
    )
    serve.set_defaults(handler=_serve)

    worker = sub.add_parser("worker", help="start a worker alone (claims queued runs)")
    worker.add_argument("--no-migrate", action="store_true", help=argparse.SUPPRESS)
    worker.add_argument("--parent", type=int, help=argparse.SUPPRESS)
    worker.set_defaults(handler=_worker)

    replay = sub.add_parser(
        "replay",
        help="the scripted human: answer a run's proposals with the oracle over HTTP",
    )
    replay.add_argument("--url", required=True, help="server base URL, e.g. http://127.0.0.1:8000")
    replay.add_argument("--token", default=os.environ.get("OVERSEER_TOKEN"), help="overseer token")
    replay.add_argument("--run", type=int, required=True, help="run id")
    replay.add_argument("--name", default="replay", help="overseer name on its decisions")
    replay.set_defaults(handler=_replay)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="overseer", description="Safe RL under human oversight: train, serve, oversee."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    try:
        from trainer.cli import add_commands
    except ImportError as exc:  # only while the trainer is being written
        print(f"overseer: the trainer's commands are unavailable ({exc})", file=sys.stderr)
    else:
        add_commands(sub)
    add_app_commands(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    from trainer.errors import OverseerError

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    for noisy in ("httpx", "alembic"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "replay" and not args.token:
        parser.error("replay needs --token (or OVERSEER_TOKEN)")
    try:
        return int(args.handler(args) or 0)
    except OverseerError as exc:
        print(f"overseer: error: {exc}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
