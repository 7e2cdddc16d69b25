"""`uavris calibrate SCENARIO measurements.csv`: fit the direct link to measured power.

Measurements are rows of (UAV position, receiver position, received power): columns
``uav_x_m, uav_y_m, uav_z_m, rx_x_m, rx_y_m, rx_z_m, rx_power_dbm``, optionally
``tx_power_dbm`` (else ``--tx-power-dbm``) and ``los`` (1/0, where the link state is
known). The path gain of a row is ``rx_power_dbm - tx_power_dbm`` (antenna gains folded
in, small-scale fading averaged by the measurement).

What is fitted, by least squares, with standard errors, 95 % intervals (Student t) and
the residuals:

* **the log-distance model** ``gain = C0 - 10 alpha log10(d / 1 m)``, both free: the
  intercept and exponent the data say, and the residual standard deviation (the
  shadowing sigma the data show); and the same with ``C0`` held at the scenario's
  ``channel.ris_c0_db``, the one exponent the scenario can take
  (``channel.uav_user_exponent`` of the ``exponent`` direct-link model: the scenario has
  one C0 for every link, so a fitted intercept cannot be written without moving the RIS
  links too);
* with a ``los`` column, the same free fit on the LoS and the NLoS rows and their offset;
* **the scenario's own model** (TR 36.777 UMi-AV, eq. (1)) on the same rows: its bias
  (mean residual, with its interval) and residual sigma, with LoS from the ``los``
  column, else the LoS-probability-weighted loss of eq. (2).

``--out FILE.yaml`` writes the scenario with ``direct_link_model: exponent`` and the
fitted exponent (the C0-held fit); the report says whether UMi-AV or the fit explains
the data better (smaller residual sigma).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from uavris_common.config import ScenarioError, load_scenario
from uavris_common.stats import t975

from .physics.pathloss import (
    UMI_AV_MAX_HEIGHT_M,
    UMI_AV_MIN_HEIGHT_M,
    los_probability_umi_av,
    pathloss_umi_av_db,
)

__all__ = ["Fit", "Measurements", "calibrate", "fit_log_distance", "read_measurements"]

COLUMNS = ("uav_x_m", "uav_y_m", "uav_z_m", "rx_x_m", "rx_y_m", "rx_z_m", "rx_power_dbm")


@dataclass(frozen=True)
class Measurements:
    distance_m: np.ndarray  # (n,) 3D UAV-receiver distance
    d2d_m: np.ndarray  # (n,) horizontal distance
    height_m: np.ndarray  # (n,) UAV height above the receiver's ground
    gain_db: np.ndarray  # (n,) rx - tx power
    los: np.ndarray | None  # (n,) bool, or None when not measured


@dataclass(frozen=True)
class Fit:
    """gain = c0_db - 10 exponent log10(d); standard errors and 95 % half-widths."""

    rows: int
    c0_db: float
    c0_se_db: float | None  # None: held fixed
    exponent: float
    exponent_se: float
    residual_sigma_db: float
    r2: float

    def ci95(self, se: float | None) -> float | None:
        dof = self.rows - (1 if self.c0_se_db is None else 2)
        return None if se is None else t975(dof) * se


def fit_log_distance(m: Measurements, mask: np.ndarray | None = None,
                     c0_db: float | None = None) -> Fit:
    """Least squares of the log-distance model on the rows in ``mask`` (all: None);
    ``c0_db`` given: the intercept held there, only the exponent fitted."""
    sel = slice(None) if mask is None else mask
    x = -10.0 * np.log10(m.distance_m[sel])
    y = m.gain_db[sel]
    n = y.size
    if n < (2 if c0_db is not None else 3):
        raise ValueError(f"{n} measurement rows are too few to fit (need "
                         f"{2 if c0_db is not None else 3})")
    if c0_db is None:
        design = np.column_stack([np.ones(n), x])
        coef, *_ = np.linalg.lstsq(design, y, rcond=None)
        resid = y - design @ coef
        dof = n - 2
        s2 = float(resid @ resid) / dof
        cov = s2 * np.linalg.inv(design.T @ design)
        c0, alpha = float(coef[0]), float(coef[1])
        c0_se, alpha_se = math.sqrt(cov[0, 0]), math.sqrt(cov[1, 1])
    else:
        yc = y - c0_db
        sxx = float(x @ x)
        alpha = float(x @ yc) / sxx
        resid = yc - alpha * x
        dof = n - 1
        s2 = float(resid @ resid) / dof
        c0, c0_se, alpha_se = float(c0_db), None, math.sqrt(s2 / sxx)
    total = float(((y - y.mean()) ** 2).sum())
    r2 = 1.0 - float(resid @ resid) / total if total > 0 else float("nan")
    return Fit(n, c0, c0_se, alpha, alpha_se, math.sqrt(s2), r2)


def read_measurements(path: Path, tx_power_dbm: float | None = None) -> Measurements:
    """The CSV (see the module docstring); ValueError naming the line and column."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        names = set(reader.fieldnames or ())
        missing = [c for c in COLUMNS if c not in names]
        if missing:
            raise ValueError(f"{path}: missing column(s) {', '.join(missing)}")
        if "tx_power_dbm" not in names and tx_power_dbm is None:
            raise ValueError(f"{path}: no tx_power_dbm column: give --tx-power-dbm")
        has_los = "los" in names
        rows = []
        for n, row in enumerate(reader, start=2):
            try:
                vals = [float(row[c]) for c in COLUMNS]
                tx = float(row["tx_power_dbm"]) if "tx_power_dbm" in names \
                    and row["tx_power_dbm"] != "" else float(tx_power_dbm)
                los = None
                if has_los:
                    if row["los"] not in ("0", "1"):
                        raise ValueError(f"los must be 0 or 1, got {row['los']!r}")
                    los = row["los"] == "1"
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{path} line {n}: {exc}") from None
            if not all(math.isfinite(v) for v in vals + [tx]):
                raise ValueError(f"{path} line {n}: a value is not finite")
            rows.append((*vals, tx, los))
    if not rows:
        raise ValueError(f"{path}: no measurement rows")
    a = np.array([r[:8] for r in rows], dtype=np.float64)
    uav, rx = a[:, 0:3], a[:, 3:6]
    d = np.linalg.norm(uav - rx, axis=1)
    if np.any(d <= 0):
        raise ValueError(f"{path}: a row has the UAV at the receiver (distance 0)")
    return Measurements(distance_m=d, d2d_m=np.linalg.norm(uav[:, :2] - rx[:, :2], axis=1),
                        height_m=uav[:, 2] - rx[:, 2], gain_db=a[:, 6] - a[:, 7],
                        los=np.array([r[8] for r in rows], dtype=bool) if has_los else None)


def _umi_av_residuals(m: Measurements, carrier_ghz: float) -> np.ndarray | None:
    """Measured gain minus UMi-AV's (None if a UAV height is outside its validity)."""
    h = m.height_m
    if not np.all((h > UMI_AV_MIN_HEIGHT_M) & (h <= UMI_AV_MAX_HEIGHT_M)):
        return None
    if m.los is not None:
        loss = pathloss_umi_av_db(m.distance_m, h, carrier_ghz, m.los)
    else:
        p = los_probability_umi_av(m.d2d_m, h)
        loss = (p * pathloss_umi_av_db(m.distance_m, h, carrier_ghz, True)
                + (1 - p) * pathloss_umi_av_db(m.distance_m, h, carrier_ghz, False))
    return m.gain_db + loss


def _fit_dict(fit: Fit) -> dict:
    out = asdict(fit)
    out["c0_ci95_db"] = fit.ci95(fit.c0_se_db)
    out["exponent_ci95"] = fit.ci95(fit.exponent_se)
    return out


def calibrate(scenario_name: str, m: Measurements) -> dict:
    """The report (see the module docstring) as a JSON-able dict."""
    sc = load_scenario(scenario_name)
    ch = sc.channel
    free = fit_log_distance(m)
    held = fit_log_distance(m, c0_db=ch.ris_c0_db)
    report: dict = {
        "scenario": sc.name, "rows": int(m.gain_db.size),
        "distance_m": [float(m.distance_m.min()), float(m.distance_m.max())],
        "log_distance_free": _fit_dict(free),
        "log_distance_c0_held": _fit_dict(held),
        "scenario_model": ch.direct_link_model,
    }
    if m.los is not None and m.los.any() and (~m.los).any():
        fl, fn = fit_log_distance(m, m.los), fit_log_distance(m, ~m.los)
        at = float(np.median(m.distance_m))
        gap = (fl.c0_db - 10 * fl.exponent * math.log10(at)) \
            - (fn.c0_db - 10 * fn.exponent * math.log10(at))
        report["los"] = _fit_dict(fl)
        report["nlos"] = _fit_dict(fn)
        report["los_minus_nlos_db_at_median_distance"] = {"distance_m": at, "db": gap}
    resid = _umi_av_residuals(m, ch.carrier_ghz)
    if resid is None:
        report["umi_av"] = None
        report["umi_av_note"] = (f"a UAV height is outside UMi-AV's ({UMI_AV_MIN_HEIGHT_M}, "
                                 f"{UMI_AV_MAX_HEIGHT_M}] m")
    else:
        n = resid.size
        sd = float(resid.std(ddof=1)) if n > 1 else float("nan")
        report["umi_av"] = {"bias_db": float(resid.mean()),
                            "bias_ci95_db": t975(n - 1) * sd / math.sqrt(n) if n > 1
                            else None,
                            "residual_sigma_db": float(math.sqrt((resid ** 2).mean()))}
    better = "log-distance fit" if resid is None or \
        held.residual_sigma_db < report["umi_av"]["residual_sigma_db"] else "UMi-AV"
    report["better_explained_by"] = better
    return report


def calibrated_scenario(scenario_name: str, report: dict):
    """The scenario with the direct link set to the C0-held log-distance fit."""
    from uavris_common.config import scenario_from_dict

    sc = load_scenario(scenario_name)
    alpha = report["log_distance_c0_held"]["exponent"]
    if not alpha > 0:
        raise ValueError(f"the fitted exponent {alpha:.3f} is not > 0: the gain does not "
                         f"fall with distance in these measurements")
    data = sc.model_dump(mode="json")
    data["name"] = f"{sc.name}-calibrated"
    held = report["log_distance_c0_held"]
    data["description"] = (f"{sc.description} Direct link calibrated on {report['rows']} "
                           f"measurements: exponent {alpha:.3f} at C0 {held['c0_db']:g} dB "
                           f"(residual sigma {held['residual_sigma_db']:.2f} dB).")
    return scenario_from_dict(data, {"channel.direct_link_model": "exponent",
                                     "channel.uav_user_exponent": round(alpha, 6)})


def _print(report: dict) -> None:
    def fit_line(name, f):
        c0 = f"C0 {f['c0_db']:.2f}" + ("" if f["c0_ci95_db"] is None
                                       else f" ± {f['c0_ci95_db']:.2f}") + " dB"
        return (f"  {name}: {c0}, exponent {f['exponent']:.3f} ± {f['exponent_ci95']:.3f}, "
                f"residual sigma {f['residual_sigma_db']:.2f} dB, R² {f['r2']:.3f} "
                f"({f['rows']} rows)")
    print(f"{report['rows']} measurements, {report['distance_m'][0]:.1f}-"
          f"{report['distance_m'][1]:.1f} m, scenario {report['scenario']}")
    print(fit_line("log-distance, free", report["log_distance_free"]))
    print(fit_line("log-distance, C0 held", report["log_distance_c0_held"]))
    for k in ("los", "nlos"):
        if k in report:
            print(fit_line(k.upper(), report[k]))
    u = report.get("umi_av")
    if u is not None:
        ci = "" if u["bias_ci95_db"] is None else f" ± {u['bias_ci95_db']:.2f}"
        print(f"  UMi-AV (the scenario's eq. (1)): bias {u['bias_db']:+.2f}{ci} dB, "
              f"residual sigma {u['residual_sigma_db']:.2f} dB")
    else:
        print(f"  UMi-AV: not applicable ({report.get('umi_av_note')})")
    print(f"  better explained by: {report['better_explained_by']}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="uavris calibrate", description=__doc__.split("\n")[0])
    p.add_argument("scenario", help="packaged scenario name or scenario file")
    p.add_argument("measurements", type=Path, help="CSV (see --help of the module)")
    p.add_argument("--tx-power-dbm", type=float, default=None,
                   help="transmit power of every row without a tx_power_dbm column")
    p.add_argument("--out", type=Path, default=None,
                   help="write the calibrated scenario (YAML) here")
    p.add_argument("--json", type=Path, default=None, help="write the report as JSON")
    args = p.parse_args(argv)
    try:
        load_scenario(args.scenario)
    except ScenarioError as exc:
        p.error(f"scenario: {exc}")
    if not args.measurements.is_file():
        p.error(f"{args.measurements}: no such file")
    try:
        m = read_measurements(args.measurements, args.tx_power_dbm)
        report = calibrate(args.scenario, m)
        out = calibrated_scenario(args.scenario, report) if args.out else None
    except ValueError as exc:
        print(f"uavris calibrate: {exc}", file=sys.stderr)
        return 1
    _print(report)
    if args.json:
        args.json.write_text(json.dumps(report, indent=1, default=float))
    if out is not None:
        import yaml

        args.out.write_text(yaml.safe_dump(out.model_dump(mode="json"), sort_keys=False))
        print(f"calibrated scenario -> {args.out} (direct_link_model exponent, "
              f"uav_user_exponent {out.channel.uav_user_exponent:g})")
    return 0
