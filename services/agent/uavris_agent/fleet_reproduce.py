"""``uavris reproduce FIGURE --gateway URL``: the figure's training runs on a fleet.

Every point that trains becomes one run of a sweep on the gateway (its scenario,
overrides, algorithm, options, seed, training episodes and batch, as ``run_point``
would train it in-process); the runs go to whatever workers the gateway has. When they
have completed, each point's training curve comes from the run's metrics and its
policy from the run's checkpoint (``GET /runs/{id}/checkpoint``), and the greedy
evaluation runs here exactly as in-process, so the numbers are the in-process ones:
runs are deterministic (tests/agent/test_fleet_reproduce.py).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from uavris_common.sweep_cli import Gateway, GatewayError, format_errors

from .figures import Point

POLL_S = 1.0


def sweep_body(point: Point) -> dict[str, Any]:
    """One run: the point's training, as a sweep of one cell."""
    return {"scenario": point.scenario, "algorithms": [point.algo], "seeds": [point.seed],
            "episodes": point.train_episodes, "num_envs": point.num_envs,
            "grid": {k: [v] for k, v in point.overrides.items()},
            "options": {point.algo: dict(point.options)} if point.options else {},
            "checkpoint_every": point.train_episodes, "log_episodes": False,
            "telemetry_every": 0}


def train_on_fleet(url: str, points: list[Point], *, progress: bool = True,
                   timeout_s: float | None = None) -> dict[str, tuple[list[dict], Any]]:
    """``{point_id: (train curve, policy state)}`` for ``points``, trained on the fleet
    behind the gateway at ``url``. RuntimeError naming the point when a run fails."""
    import os

    from .reproduce import CURVE_KEYS
    from .run_files import load_checkpoint

    if not points:
        return {}
    gw = Gateway(url, os.environ.get("UAVRIS_API_TOKEN") or None)
    runs: dict[str, str] = {}  # point_id -> run id
    try:
        for p in points:
            sweep = gw.call("POST", "/sweeps", sweep_body(p))
            runs[p.point_id] = sweep["runs"][0]["run_id"]
    except GatewayError as exc:
        raise RuntimeError(f"the gateway refused a point's run:\n{format_errors(exc.detail)}") \
            from None
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(runs), desc="fleet runs", unit="run", file=sys.stderr,
                   dynamic_ncols=True)
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    pending = dict(runs)
    try:
        while pending:
            for pid, rid in list(pending.items()):
                run = gw.call("GET", f"/runs/{rid}")
                if run["status"] == "completed":
                    del pending[pid]
                    if bar is not None:
                        bar.update(1)
                elif run["status"] in ("failed", "stopped"):
                    raise RuntimeError(f"run {rid} of point {pid} {run['status']}: "
                                       f"{run['reason']}")
            if pending:
                if deadline is not None and time.monotonic() > deadline:
                    raise TimeoutError(f"{len(pending)} fleet run(s) not done in {timeout_s} s")
                time.sleep(POLL_S)
    finally:
        if bar is not None:
            bar.close()
    out: dict[str, tuple[list[dict], Any]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for pid, rid in runs.items():
            rows = gw.call("GET", f"/runs/{rid}/metrics")["rows"]
            curve = [{"episode": r["episode"],
                      **{k: r["metrics"][k] for k in CURVE_KEYS if k != "episode"}}
                     for r in rows]
            path = Path(tmp) / f"{rid}.pt"
            _download(gw, f"/runs/{rid}/checkpoint", path)
            out[pid] = (curve, load_checkpoint(path)["agent"]["policy"])
    return out


FILE_WAIT_S = 30.0  # a run's last files may land a moment after it reads "completed"


def _download(gw: Gateway, path: str, dest: Path) -> None:
    import urllib.error
    import urllib.request

    req = urllib.request.Request(gw.url + path)
    if gw.token:
        req.add_header("Authorization", f"Bearer {gw.token}")
    deadline = time.monotonic() + FILE_WAIT_S
    while True:
        try:
            with urllib.request.urlopen(req, timeout=gw.timeout_s) as resp:
                dest.write_bytes(resp.read())
            return
        except urllib.error.HTTPError as exc:
            # the agent writes (or ships) its final checkpoint after the run's last
            # acknowledgement: a 404 right after "completed" is that, for a while
            if exc.code != 404 or time.monotonic() > deadline:
                raise
            time.sleep(POLL_S)
