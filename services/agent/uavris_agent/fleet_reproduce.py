"""``uavris reproduce FIGURE --gateway URL``: the figure's training runs on a fleet.

Every training the points need becomes one run of a sweep on the gateway (its
scenario, overrides, algorithm, options, seed, training episodes and batch, as
``run_point`` would train it in-process; points with the same environment, seed and
length share one); the runs go to whatever workers the gateway has. When they have
completed, each training curve comes from the run's metrics and the policy from the
run's checkpoint (``GET /runs/{id}/checkpoint``), stored where the in-process trainer
keeps its own (``OUT/trained``), and the greedy evaluation runs here exactly as
in-process, so the numbers are the in-process ones: runs are deterministic
(tests/agent/test_fleet_reproduce.py). The runs submitted are recorded in
``OUT/fleet-runs.json``, so an interrupted reproduction reattaches to them.
"""

from __future__ import annotations

import json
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


LEDGER_NAME = "fleet-runs.json"  # OUT/fleet-runs.json: {train_id: run id} submitted


def _ledger(out: Path) -> dict[str, str]:
    path = out / LEDGER_NAME
    if not path.is_file():
        return {}
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError:
        return {}  # a torn ledger: its runs are submitted again
    return {str(k): str(v) for k, v in data.items()} if isinstance(data, dict) else {}


def _write_ledger(out: Path, ledger: dict[str, str]) -> None:
    from .run_files import atomic_write_text

    atomic_write_text(out / LEDGER_NAME, json.dumps(ledger, indent=1, sort_keys=True) + "\n")


def _status(gw: Gateway, run_id: str) -> dict[str, Any] | None:
    try:
        return gw.call("GET", f"/runs/{run_id}")
    except GatewayError as exc:
        if exc.status == 404:  # a gateway that has forgotten it (another data dir)
            return None
        raise


def train_on_fleet(url: str, points: list[Point], out_dir: str | Path, *,
                   progress: bool = True, timeout_s: float | None = None) -> int:
    """Train on the fleet behind the gateway at ``url`` every training the points need
    that ``OUT/trained`` lacks, one run per training (points of several figures with
    the same environment, seed and length share one), and store each as the in-process
    trainer does (``OUT/trained/<train_id>.pt``). The runs submitted are kept in
    ``OUT/fleet-runs.json``: a later sitting waits for those still queued or running
    and fetches the completed ones instead of training them again. Returns how many
    trainings it stored; RuntimeError naming the point when a run fails."""
    import os

    from .figure_point import CURVE_KEYS, point_scenario, save_trained, train_id
    from .run_files import checkpoint_scenario, load_checkpoint

    out = Path(out_dir)
    need: dict[str, tuple[Point, Any]] = {}
    for p in points:
        env = point_scenario(p)
        tid = train_id(p, env)
        if not (out / "trained" / f"{tid}.pt").is_file():
            need.setdefault(tid, (p, env))
    if not need:
        return 0
    gw = Gateway(url, os.environ.get("UAVRIS_API_TOKEN") or None)
    ledger = _ledger(out)
    runs: dict[str, str] = {}  # train_id -> run id
    try:
        for tid, (p, _env) in need.items():
            known = ledger.get(tid)
            status = _status(gw, known) if known else None
            if status is not None and status["status"] not in ("failed", "stopped"):
                runs[tid] = known  # submitted by an earlier sitting: wait for it
                continue
            sweep = gw.call("POST", "/sweeps", sweep_body(p))
            runs[tid] = ledger[tid] = sweep["runs"][0]["run_id"]
            _write_ledger(out, ledger)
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
            for tid, rid in list(pending.items()):
                run = gw.call("GET", f"/runs/{rid}")
                if run["status"] == "completed":
                    del pending[tid]
                    if bar is not None:
                        bar.update(1)
                elif run["status"] in ("failed", "stopped"):
                    raise RuntimeError(f"run {rid} of point {need[tid][0].series} x="
                                       f"{need[tid][0].x} {run['status']}: {run['reason']}")
            if pending:
                if deadline is not None and time.monotonic() > deadline:
                    raise TimeoutError(f"{len(pending)} fleet run(s) not done in {timeout_s} s")
                time.sleep(POLL_S)
    finally:
        if bar is not None:
            bar.close()
    with tempfile.TemporaryDirectory() as tmp:
        for tid, rid in runs.items():
            point, env = need[tid]
            rows = gw.call("GET", f"/runs/{rid}/metrics")["rows"]
            curve = [{"episode": r["episode"],
                      **{k: r["metrics"][k] for k in CURVE_KEYS if k != "episode"}}
                     for r in rows]
            path = Path(tmp) / f"{rid}.pt"
            _download(gw, f"/runs/{rid}/checkpoint", path)
            ckpt = load_checkpoint(path)
            trained_in = checkpoint_scenario(ckpt).stable_hash()
            if trained_in != env.stable_hash():
                raise RuntimeError(f"run {rid} of {point.series}: trained in environment "
                                   f"{trained_in}, the point plays {env.stable_hash()}")
            save_trained(out, tid, curve, ckpt["agent"]["policy"], env)
    return len(runs)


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
