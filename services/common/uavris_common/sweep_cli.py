"""``uavris sweep FILE.yaml --gateway URL``: submit a sweep and follow it to the end.

The file is the body of ``POST /sweeps`` in YAML (or JSON), e.g.::

    scenario: small
    algorithms: [random, static]
    seeds: [0, 1]
    episodes: 2
    grid: {access.multiple_access: [noma, oma]}

A progress bar counts finished runs (and episodes); at the end the per-cell table
(mean +- 95 % interval over seeds) is printed and, with ``--out``, ``results.csv``
is written. Exit status: 0 completed, 1 failed or stopped, 2 bad input (the
gateway's 422 names the field), 3 gateway unreachable. ``UAVRIS_API_TOKEN`` is sent
as the bearer token. Only the standard library talks HTTP here.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import yaml

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_UNAVAILABLE = 0, 1, 2, 3
POLL_S = 1.0


class GatewayError(RuntimeError):
    def __init__(self, status: int, detail: Any):
        super().__init__(f"HTTP {status}: {detail}")
        self.status = status
        self.detail = detail


class Gateway:
    """The few calls a sweep needs, over urllib."""

    def __init__(self, url: str, token: str | None = None, timeout_s: float = 30.0):
        self.url = url.rstrip("/")
        self.token = token
        self.timeout_s = timeout_s

    def call(self, method: str, path: str, body: Any = None, *, raw: bool = False) -> Any:
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.url + path, data=data, method=method)
        if data is not None:
            req.add_header("Content-Type", "application/json")
        if self.token:
            req.add_header("Authorization", f"Bearer {self.token}")
        try:
            with urllib.request.urlopen(req, timeout=self.timeout_s) as resp:
                text = resp.read().decode()
        except urllib.error.HTTPError as exc:
            text = exc.read().decode(errors="replace")
            try:
                detail = json.loads(text).get("detail", text)
            except (ValueError, AttributeError):
                detail = text
            raise GatewayError(exc.code, detail) from None
        return text if raw else json.loads(text)


def format_errors(detail: Any) -> str:
    if isinstance(detail, list):
        return "\n".join(f"  {'.'.join(str(p) for p in e.get('loc', []))}: {e.get('msg')}"
                         for e in detail if isinstance(e, dict))
    return f"  {detail}"


def format_cells(sweep: dict[str, Any], metrics: tuple[str, ...]) -> str:
    lines = []
    for cell in sweep.get("cells", []):
        parts = []
        for m in metrics:
            v = cell["metrics"].get(m)
            if v is not None:
                ci = "" if v["ci95"] is None else f" ± {v['ci95']:.4g}"
                parts.append(f"{m} {v['mean']:.4g}{ci}")
        lines.append(f"  {cell['label']:<32} {cell['algorithm']:<10} "
                     f"{cell['completed']}/{cell['runs']} runs  " + ", ".join(parts))
    return "\n".join(lines)


def follow(gw: Gateway, sweep: dict[str, Any], *, progress: bool,
           poll_s: float = POLL_S, timeout_s: float | None = None) -> dict[str, Any]:
    """Poll the sweep until it ends; a tqdm bar of finished runs meanwhile."""
    bar = None
    total = sweep["progress"]["runs"]
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, unit="run", desc=sweep["id"], dynamic_ncols=True)
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    try:
        while True:
            p = sweep["progress"]
            done = p["completed"] + p["failed"] + p["stopped"]
            if bar is not None:
                bar.update(done - bar.n)
                bar.set_postfix({"running": p["running"], "failed": p["failed"],
                                 "ep": f"{p['episodes_done']}/{p['episodes_total']}"},
                                refresh=False)
            if sweep["status"] in ("completed", "failed", "stopped"):
                return sweep
            if deadline is not None and time.monotonic() > deadline:
                raise TimeoutError(f"sweep {sweep['id']} still {sweep['status']} after "
                                   f"{timeout_s:g} s")
            time.sleep(poll_s)
            sweep = gw.call("GET", f"/sweeps/{sweep['id']}")
    finally:
        if bar is not None:
            bar.close()


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="uavris sweep", description="Submit a sweep (the body "
                                "of POST /sweeps, as YAML or JSON) to a gateway and follow it.")
    p.add_argument("file", help="sweep file (YAML/JSON)")
    p.add_argument("--gateway", default=os.environ.get("UAVRIS_GATEWAY",
                                                       "http://127.0.0.1:8000"),
                   help="gateway URL (default UAVRIS_GATEWAY or http://127.0.0.1:8000)")
    p.add_argument("--out", help="write the sweep's results.csv here")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--no-wait", action="store_true", help="submit, print the id, exit")
    p.add_argument("--timeout", type=float, default=None, help="give up after seconds")
    p.add_argument("--metrics", default="reward,energy_j,satisfied_fraction",
                   help="columns of the printed table")
    args = p.parse_args(argv)
    try:
        body = yaml.safe_load(Path(args.file).read_text())
    except (OSError, yaml.YAMLError) as exc:
        print(f"uavris sweep: cannot read {args.file}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if not isinstance(body, dict):
        print(f"uavris sweep: {args.file} must hold a mapping (the sweep's fields)",
              file=sys.stderr)
        return EXIT_USAGE
    gw = Gateway(args.gateway, os.environ.get("UAVRIS_API_TOKEN") or None)
    sweep: dict[str, Any] = {"id": "?"}
    try:
        sweep = gw.call("POST", "/sweeps", body)
        print(f"sweep {sweep['id']}: {sweep['progress']['runs']} runs", file=sys.stderr)
        if args.no_wait:
            print(sweep["id"])
            return EXIT_OK
        sweep = follow(gw, sweep, progress=not args.no_progress, timeout_s=args.timeout)
        if args.out:
            Path(args.out).write_text(gw.call("GET", f"/sweeps/{sweep['id']}/results.csv",
                                              raw=True))
    except GatewayError as exc:
        what = "invalid sweep" if exc.status == 422 else f"gateway refused (HTTP {exc.status})"
        print(f"uavris sweep: {what}:\n{format_errors(exc.detail)}", file=sys.stderr)
        return EXIT_USAGE if exc.status in (404, 409, 422) else EXIT_FAILED
    except (urllib.error.URLError, OSError) as exc:
        print(f"uavris sweep: gateway {args.gateway} not reachable: {exc}", file=sys.stderr)
        return EXIT_UNAVAILABLE
    except TimeoutError as exc:
        print(f"uavris sweep: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print(f"\nuavris sweep: interrupted; the sweep goes on (POST /sweeps/{sweep['id']}"
              f"/stop stops it)", file=sys.stderr)
        return 130
    print(f"sweep {sweep['id']} {sweep['status']}")
    print(format_cells(sweep, tuple(m for m in args.metrics.split(",") if m)))
    return EXIT_OK if sweep["status"] == "completed" else EXIT_FAILED
