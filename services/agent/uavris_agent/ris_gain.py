"""``uavris reproduce ris-gain``: where does a RIS add >= 3 dB to a user's channel?

A sweep over the RIS height, the RIS-hot-spot distance and the number of elements N
in the geometry family of the ``ris-compact`` scenario (:func:`courtyard_boxes`): a
courtyard closed by three 15 m blocks and, on its south side, a tower whose north
facade carries the RIS; the users roam a hot-spot square in the courtyard; the UAV
flies at 30 m anywhere over a 300 m x 300 m area. For every grid point the simulator
draws ``batch`` placements (UAV uniform over the area, users uniform over the
hot-spot, as at reset) with their shadowing and fading, and compares, per user, the
channel gain ||h_k||^2 (the MRT beam gain, eqs. (7)-(8)) with the RIS aligned to that
user in closed form (:func:`uavris_sim.physics.ris.mrt_aligned_phases`, quantised to
the RIS levels) against the gain without a RIS (the direct row alone). Also reported:
the same with random phases, and the best-case reflected power over the direct power
(every element in phase, the issue's "best-case reflected path").

Outputs, like the paper figures: ``ris-gain.csv`` (one row per grid point and seed),
``ris-gain.json`` (means and 95 % intervals over seeds) and ``ris-gain.png`` (one
heat map per N: share of user-slots with >= 3 dB, RIS height against distance).
``--budget quick`` is a 5 x 3 x 3 grid (under a minute on two cores);
``--budget full`` the finer one.
"""

from __future__ import annotations

import csv
import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

BASE_SCENARIO = "ris-compact"

# The family's fixed geometry (ris-compact, docs/model.md "A geometry where the RIS matters").
CENTRE_X_M = 150.0  # the courtyard's axis; the RIS sits on it at y = 0, facing +y
COURTYARD_HALF_WIDTH_M = 10.0  # inner half-width (x) of the courtyard
BLOCK_DEPTH_M = 18.0  # thickness of the courtyard's blocks
BLOCK_HEIGHT_M = 15.0  # roofs of the blocks around the courtyard
NORTH_GAP_M = 10.0  # from the hot-spot's north edge to the north block
TOWER_HALF_WIDTH_M = 15.0
TOWER_DEPTH_M = 20.0
TOWER_MIN_HEIGHT_M = 30.0  # the tower is at least this tall, and 5 m above the RIS
HOTSPOT_HALF_SIZE_M = 8.0

GAIN_THRESHOLD_DB = 3.0


@dataclass(frozen=True)
class Grid:
    ris_height_m: tuple[float, ...]
    hotspot_distance_m: tuple[float, ...]
    ris_shapes: tuple[tuple[int, int], ...]  # (num_elements_h, num_elements_v)
    batch: int


GRIDS = {
    "quick": Grid((10.0, 15.0, 20.0, 30.0, 50.0), (12.0, 24.0, 48.0),
                  ((6, 4), (8, 8), (16, 16)), batch=256),
    "full": Grid((10.0, 15.0, 20.0, 25.0, 30.0, 40.0, 60.0, 80.0),
                 (10.0, 12.0, 16.0, 20.0, 30.0, 40.0, 60.0, 80.0),
                 ((6, 4), (6, 6), (8, 8), (10, 10), (12, 12), (16, 16)), batch=512),
}


def courtyard_boxes(hotspot_distance_m: float, ris_height_m: float) -> list[dict[str, float]]:
    """The buildings of the family: the RIS tower (south of y = 0) and the courtyard's
    west, east and north blocks, the north block ``NORTH_GAP_M`` beyond the hot-spot.

    hotspot_distance_m: horizontal distance from the RIS facade (y = 0) to the hot-spot
    centre, > HOTSPOT_HALF_SIZE_M (the hot-spot must not reach the facade).
    ris_height_m: the RIS centre's height (the tower is built 5 m above it, >= 30 m).
    """
    d = float(hotspot_distance_m)
    if not d > HOTSPOT_HALF_SIZE_M:
        raise ValueError(f"hotspot_distance_m must exceed {HOTSPOT_HALF_SIZE_M} m, got {d!r}")
    if not ris_height_m > 0:
        raise ValueError(f"ris_height_m must be > 0, got {ris_height_m!r}")
    cx, w, t, h = CENTRE_X_M, COURTYARD_HALF_WIDTH_M, BLOCK_DEPTH_M, BLOCK_HEIGHT_M
    north = d + HOTSPOT_HALF_SIZE_M + NORTH_GAP_M  # inner edge of the north block
    tower = max(TOWER_MIN_HEIGHT_M, float(ris_height_m) + 5.0)

    def box(x0, x1, y0, y1, height):
        return {"x_min_m": x0, "x_max_m": x1, "y_min_m": y0, "y_max_m": y1, "height_m": height}

    return [
        box(cx - TOWER_HALF_WIDTH_M, cx + TOWER_HALF_WIDTH_M, -TOWER_DEPTH_M, 0.0, tower),
        box(cx - w - t, cx - w, 0.0, north + t, h),  # west block
        box(cx + w, cx + w + t, 0.0, north + t, h),  # east block
        box(cx - w - t, cx + w + t, north, north + t, h),  # north block
    ]


def family_overrides(ris_height_m: float, hotspot_distance_m: float, num_elements_h: int,
                     num_elements_v: int) -> dict[str, Any]:
    """Overrides of ``ris-compact`` that place one point of the family."""
    return {
        "ris.position_m": (CENTRE_X_M, 0.0, float(ris_height_m)),
        "ris.num_elements_h": int(num_elements_h),
        "ris.num_elements_v": int(num_elements_v),
        "users.hotspot_center_m": (CENTRE_X_M, float(hotspot_distance_m)),
        "users.hotspot_half_size_m": HOTSPOT_HALF_SIZE_M,
        "buildings.boxes": courtyard_boxes(hotspot_distance_m, ris_height_m),
    }


def user_gains(scenario, batch: int, seed: int) -> dict[str, np.ndarray]:
    """Per (placement, user) channel gains of one batch of reset placements, (B, K) each.

    Keys: ``none`` ||h_d,k||^2; ``aligned`` ||h_k||^2 with the phases aligned to user k
    (closed form, quantised to the RIS levels); ``random`` with the reset's random
    phases; ``best_reflected`` the reflected power with every element in phase
    (sum_m (sum_n |[h_S,k]_n| |[H_U,S]_{n,m}|)^2); and the LoS flags ``los_uav_user``,
    ``los_ris_user`` (B, K), ``los_uav_ris`` (B,).
    """
    from uavris_sim import BatchedSim
    from uavris_sim.physics import ris
    from uavris_sim.world import combined, draw_channels

    # 'random': the reset's phases stay uniform (the 'aligned' mode would already align
    # them to user 0 at reset, which would bias the random-phase reference)
    sim = BatchedSim(scenario, batch, **{"ris__mode": "random"})
    sim.reset(seed)
    p, st = sim.params, sim.state
    if not p.has_ris:
        raise ValueError("user_gains needs a scenario with a RIS (ris.mode != 'none')")
    ch = draw_channels(st.uav_xy_m, st.user_xy_m, p, sim.rng)
    hd, hs, H = ch.h_direct, ch.h_ris_user, ch.H_uav_ris
    levels = p.scenario.ris.phase_levels
    none = np.sum(np.abs(hd) ** 2, axis=2)
    aligned = np.empty_like(none)
    for k in range(p.num_users):
        theta = ris.mrt_aligned_phases(hd[:, k], hs[:, k], H)
        idx = ris.quantise_phase_index(theta, levels)
        aligned[:, k] = np.sum(np.abs(combined(ch, idx, p)[:, k]) ** 2, axis=1)
    random = np.sum(np.abs(combined(ch, st.phase_index, p)) ** 2, axis=2)
    best = np.sum(np.einsum("bkn,bnm->bkm", np.abs(hs), np.abs(H)) ** 2, axis=2)
    return {"none": none, "aligned": aligned, "random": random, "best_reflected": best,
            "los_uav_user": ch.los_uav_user, "los_ris_user": ch.los_ris_user,
            "los_uav_ris": ch.los_uav_ris}


def _db(x: np.ndarray) -> np.ndarray:
    return 10.0 * np.log10(np.maximum(x, 1e-300))


def point_metrics(g: dict[str, np.ndarray]) -> dict[str, float]:
    """The sweep's numbers for one batch of :func:`user_gains`."""
    gain_db = _db(g["aligned"] / g["none"])
    random_db = _db(g["random"] / g["none"])
    refl_db = _db(g["best_reflected"] / g["none"])
    return {
        "frac_gain_ge_3db": float(np.mean(gain_db >= GAIN_THRESHOLD_DB)),
        "median_gain_db": float(np.median(gain_db)),
        "frac_random_gain_ge_3db": float(np.mean(random_db >= GAIN_THRESHOLD_DB)),
        "median_random_gain_db": float(np.median(random_db)),
        "median_reflected_over_direct_db": float(np.median(refl_db)),
        "frac_reflected_within_3db": float(np.mean(refl_db >= -GAIN_THRESHOLD_DB)),
        "los_uav_user": float(np.mean(g["los_uav_user"])),
        "los_uav_ris": float(np.mean(g["los_uav_ris"])),
        "los_ris_user": float(np.mean(g["los_ris_user"])),
    }


METRICS = ("frac_gain_ge_3db", "median_gain_db", "frac_random_gain_ge_3db",
           "median_random_gain_db", "median_reflected_over_direct_db",
           "frac_reflected_within_3db", "los_uav_user", "los_uav_ris", "los_ris_user")
CSV_COLUMNS = ("ris_height_m", "hotspot_distance_m", "num_elements_h", "num_elements_v",
               "num_elements", "seed", "samples", "scenario_hash") + METRICS + ("physics_version",)


def sweep(grid: Grid, seeds: int, base_seed: int = 0, progress: bool = False) -> list[dict]:
    """One row per (RIS height, distance, RIS shape, seed); seed s draws rows s*B.."""
    from uavris_common.config import load_scenario
    from uavris_sim.physics_version import PHYSICS_VERSION

    rows = []
    cells = [(z, d, shape) for shape in grid.ris_shapes for z in grid.ris_height_m
             for d in grid.hotspot_distance_m]
    for i, (z, d, (nh, nv)) in enumerate(cells):
        scenario = load_scenario(BASE_SCENARIO, family_overrides(z, d, nh, nv))
        for s in range(base_seed, base_seed + seeds):
            g = user_gains(scenario, grid.batch, seed=s * grid.batch)
            rows.append({"ris_height_m": z, "hotspot_distance_m": d, "num_elements_h": nh,
                         "num_elements_v": nv, "num_elements": nh * nv, "seed": s,
                         "samples": int(g["none"].size),
                         "scenario_hash": scenario.stable_hash()} | point_metrics(g)
                        | {"physics_version": PHYSICS_VERSION})
        if progress:
            print(f"ris-gain: {i + 1}/{len(cells)} grid points", flush=True)
    return rows


def aggregate(rows: list[dict]) -> list[dict]:
    """Mean and 95 % t-interval over seeds per grid point."""
    from .stats import ci95_half_width

    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        key = (r["ris_height_m"], r["hotspot_distance_m"], r["num_elements_h"],
               r["num_elements_v"])
        groups.setdefault(key, []).append(r)
    out = []
    for (z, d, nh, nv), members in groups.items():
        agg: dict[str, Any] = {"ris_height_m": z, "hotspot_distance_m": d,
                               "num_elements_h": nh, "num_elements_v": nv,
                               "num_elements": nh * nv,
                               "seeds": sorted(m["seed"] for m in members),
                               "samples": int(sum(m["samples"] for m in members))}
        for metric in METRICS:
            vals = [m[metric] for m in members]
            ci = ci95_half_width(vals)
            agg[metric] = {"mean": round(float(np.mean(vals)), 6),
                           "ci95": None if ci is None else round(ci, 6)}
        out.append(agg)
    return out


def _atomic_write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(fd, "w", newline="") as f:
        f.write(text)
    os.replace(tmp, path)


def write_csv(path: Path, rows: list[dict]) -> None:
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_COLUMNS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (round(v, 6) if isinstance(v, float) else v) for k, v in r.items()})
    _atomic_write(path, buf.getvalue())


def plot(aggregates: list[dict], path: Path, budget: str, marker=None,
         uav_altitude_m: float | None = None) -> None:
    """One heat map per RIS shape: share of user-slots with >= 3 dB (colour, and the
    number in each cell), RIS height (rows) against hot-spot distance (columns).
    ``marker``: (ris_height_m, hotspot_distance_m, num_elements) to frame in red (the
    packaged scenario's point), or None."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shapes = sorted({(a["num_elements_h"], a["num_elements_v"]) for a in aggregates},
                    key=lambda s: s[0] * s[1])
    zs = sorted({a["ris_height_m"] for a in aggregates})
    ds = sorted({a["hotspot_distance_m"] for a in aggregates})
    cols = min(3, len(shapes))
    rows = -(-len(shapes) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.8 * cols + 1.0, 3.8 * rows + 0.6),
                             squeeze=False, gridspec_kw={"hspace": 0.35})
    flat = axes.ravel().tolist()
    for ax in flat[len(shapes):]:
        ax.set_visible(False)
    im = None
    for ax, (nh, nv) in zip(flat, shapes):
        grid = np.full((len(zs), len(ds)), np.nan)
        for a in aggregates:
            if (a["num_elements_h"], a["num_elements_v"]) == (nh, nv):
                grid[zs.index(a["ris_height_m"]), ds.index(a["hotspot_distance_m"])] = \
                    a["frac_gain_ge_3db"]["mean"]
        im = ax.imshow(grid, origin="lower", vmin=0.0, vmax=1.0, cmap="viridis", aspect="auto")
        for i in range(len(zs)):
            for j in range(len(ds)):
                if np.isfinite(grid[i, j]):
                    ax.text(j, i, f"{100 * grid[i, j]:.0f}", ha="center", va="center",
                            fontsize=7, color="white" if grid[i, j] < 0.6 else "black")
        if marker is not None and marker[2] == nh * nv and marker[0] in zs and marker[1] in ds:
            ax.add_patch(plt.Rectangle((ds.index(marker[1]) - 0.5, zs.index(marker[0]) - 0.5),
                                       1.0, 1.0, fill=False, edgecolor="red", linewidth=2.0))
        ax.set_xticks(range(len(ds)), [f"{d:g}" for d in ds], fontsize=7)
        ax.set_yticks(range(len(zs)), [f"{z:g}" for z in zs], fontsize=7)
        ax.set_xlabel("RIS-hot-spot distance (m)", fontsize=8)
        ax.set_ylabel("RIS height (m)", fontsize=8)
        ax.set_title(f"N = {nh * nv} ({nh} x {nv})", fontsize=9)
    cbar = fig.colorbar(im, ax=flat[:len(shapes)], shrink=0.9)
    cbar.set_label("user-slots where the aligned RIS adds >= 3 dB", fontsize=8)
    fig.suptitle(f"Where the RIS matters ({BASE_SCENARIO} family, budget: {budget}; "
                 f"blocks {BLOCK_HEIGHT_M:g} m"
                 + ("" if uav_altitude_m is None else f", UAV {uav_altitude_m:g} m")
                 + f"; red: {BASE_SCENARIO})", fontsize=9)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)


def read_csv(path: Path) -> list[dict]:
    """The rows of a ``ris-gain.csv`` (inverse of :func:`write_csv`, floats rounded)."""
    ints = {"num_elements_h", "num_elements_v", "num_elements", "seed", "samples",
            "physics_version"}
    with Path(path).open(newline="") as f:
        # (a file made before versions were recorded has no physics_version column)
        return [{k: (v if k == "scenario_hash" else int(v) if k in ints else float(v))
                 for k, v in row.items() if v != "" or k != "physics_version"}
                for row in csv.DictReader(f)]


def _rows_version(rows: list[dict]) -> int | None:
    """The physics version of every row, or None (none recorded, or mixed)."""
    versions = {row.get("physics_version") for row in rows}
    return versions.pop() if len(versions) == 1 else None


def _summary_text(summary: dict) -> str:
    """JSON with one aggregate per line (384 of them in the full grid)."""
    head = {k: v for k, v in summary.items() if k != "aggregates"}
    lines = [f" {json.dumps(k)}: {json.dumps(v)}," for k, v in head.items()]
    aggs = ",\n".join("  " + json.dumps(a) for a in summary["aggregates"])
    return "{\n" + "\n".join(lines) + '\n "aggregates": [\n' + aggs + "\n ]\n}\n"


def write_summary(out_dir: str | Path, budget: str, seeds: int, batch: int) -> dict:
    """ris-gain.json and ris-gain.png from ``out_dir/ris-gain.csv`` (so the committed
    aggregates and figure can be recomputed from the committed CSV)."""
    from uavris_common.config import load_scenario

    out = Path(out_dir)
    rows = read_csv(out / "ris-gain.csv")
    aggregates = aggregate(rows)
    base = load_scenario(BASE_SCENARIO)
    marker = (base.ris.position_m[2], base.users.hotspot_center_m[1], base.ris.num_elements)
    summary = {"figure": "ris-gain", "budget": budget, "seeds": seeds,
               "batch_per_seed": batch, "base_scenario": BASE_SCENARIO,
               "threshold_db": GAIN_THRESHOLD_DB,
               "base_point": {"ris_height_m": marker[0], "hotspot_distance_m": marker[1],
                              "num_elements": marker[2]},
               "points": len(aggregates), "physics_version": _rows_version(rows),
               "aggregates": aggregates}
    _atomic_write(out / "ris-gain.json", _summary_text(summary))
    plot(aggregates, out / "ris-gain.png", budget, marker, base.uav.altitude_m)
    return summary


def reproduce(budget: str, seeds: int, out_dir: str | Path, progress: bool = True) -> dict:
    """Run the sweep and write ris-gain.{csv,json,png} under ``out_dir``."""
    if budget not in GRIDS:
        raise ValueError(f"unknown budget {budget!r}; allowed: {', '.join(GRIDS)}")
    if seeds < 1:
        raise ValueError(f"seeds must be >= 1, got {seeds}")
    grid = GRIDS[budget]
    rows = sweep(grid, seeds, progress=progress)
    write_csv(Path(out_dir) / "ris-gain.csv", rows)
    return write_summary(out_dir, budget, seeds, grid.batch)
