"""``uavris api`` / ``python -m uavris_api``: serve the gateway with uvicorn.

Settings come from ``UAVRIS_*`` environment variables (``uavris_common.settings``);
the flags below override the few that matter here. Binds 127.0.0.1:8000 by default.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uavris api",
                                description="Run the REST gateway (settings: UAVRIS_* "
                                "environment variables; flags override them).")
    p.add_argument("--host", help="bind address (default UAVRIS_API_HOST or 127.0.0.1)")
    p.add_argument("--port", type=int, help="port (default UAVRIS_API_PORT or 8000)")
    p.add_argument("--data-dir", help="data folder (default UAVRIS_DATA_DIR or ./data)")
    p.add_argument("--niceness", type=int, help="CPU niceness to run at, 0..19 (default "
                   "UAVRIS_API_NICENESS or 10: training nodes on the same machine go first)")
    p.add_argument("--no-zenoh", action="store_true",
                   help="no Zenoh session: scenarios, stored runs and episodes only")
    return p


def lower_priority(niceness: int) -> int:
    """Make this process's niceness at least ``niceness`` (lowering priority needs no
    privilege; it is never raised); returns the niceness now in force."""
    current = os.getpriority(os.PRIO_PROCESS, 0)
    if niceness > current:
        try:
            os.setpriority(os.PRIO_PROCESS, 0, niceness)
        except OSError as exc:  # e.g. a seccomp profile that forbids it: run as we are
            logging.getLogger(__name__).warning("could not set niceness %d: %s", niceness, exc)
    return os.getpriority(os.PRIO_PROCESS, 0)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(sys.argv[1:] if argv is None else argv)
    from pydantic import ValidationError
    from uavris_common.settings import Settings

    try:
        settings = Settings()
        update = {}
        if args.host is not None:
            update["api_host"] = args.host
        if args.port is not None:
            update["api_port"] = args.port
        if args.data_dir is not None:
            update["data_dir"] = Path(args.data_dir)
        if args.niceness is not None:
            update["api_niceness"] = args.niceness
        if update:
            settings = Settings.model_validate({**settings.model_dump(), **update})
    except ValidationError as exc:
        print(f"uavris api: error: {exc.errors()[0]['loc']}: {exc.errors()[0]['msg']}",
              file=sys.stderr)
        return 2
    logging.basicConfig(level=settings.log_level,
                        format="%(asctime)s api %(levelname)s %(name)s: %(message)s")
    # Before any thread starts: on Linux a thread inherits its creator's niceness.
    lower_priority(settings.api_niceness)

    import uvicorn

    from .main import create_app

    app = create_app(settings, zenoh=not args.no_zenoh)
    config = uvicorn.Config(app, host=settings.api_host, port=settings.api_port,
                            log_level=settings.log_level.lower(), lifespan="on",
                            timeout_graceful_shutdown=5, access_log=False)
    server = uvicorn.Server(config)
    server.run()
    # uvicorn sets should_exit on SIGINT/SIGTERM; a failed startup leaves started False.
    return 0 if server.started else 1


if __name__ == "__main__":
    raise SystemExit(main())
