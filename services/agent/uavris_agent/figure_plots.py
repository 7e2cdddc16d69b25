"""A reproduced figure's plots: energy next to the satisfied fraction (lines per series
or grouped bars), and every trained point's training curve."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .figures import FIGURE_TITLES, Point


_POLICY_STYLE = {"D-DQN": "-", "PPO-batched": "--", "best constant": ":"}
_POLICY_MARKER = {"D-DQN": "o", "PPO-batched": "s", "best constant": "^", "static": "x",
                  "greedy": "d"}
_REF_COLOR = {"static": "0.45", "greedy": "black"}


def plot(figure: str, aggregates: list[dict], path: Path, budget: str) -> None:
    """Energy (top) next to the satisfied fraction (bottom); lines per series (colour:
    configuration, style: policy), or grouped bars for the figures without an x axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    title, xlabel, ylabel = FIGURE_TITLES[figure]
    if figure == "rate-over-time":
        metrics = [("sum_rate_mbps", ylabel)]
    elif figure == "convergence":  # the objective too: energy alone hides unserved users
        metrics = [("reward", "return per episode (exploring)"), ("energy_j", ylabel),
                   ("satisfied_fraction", "user-slots at R_min")]
    else:
        metrics = [("energy_j", ylabel), ("satisfied_fraction", "user-slots at R_min")]
    fig, axes = plt.subplots(len(metrics), 1, figsize=(8, 4.2 * len(metrics)), squeeze=False)
    series = list(dict.fromkeys(a["series"] for a in aggregates))
    groups = list(dict.fromkeys(a.get("group") or "" for a in aggregates))
    colors = {g: f"C{i}" for i, g in enumerate(g for g in groups if g)}
    for ax, (metric, label) in zip(axes[:, 0], metrics):
        if figure in ("ablation", "energy-models", "claims"):
            _bars(ax, aggregates, metric)
        else:
            xkey = "index" if figure in ("convergence", "rate-over-time") else "x"
            for s in series:
                pts = sorted((a for a in aggregates if a["series"] == s and metric in a),
                             key=lambda a: a[xkey])
                if not pts:
                    continue
                xs = np.array([a[xkey] for a in pts], dtype=np.float64)
                ys = np.array([a[metric]["mean"] for a in pts])
                if figure == "convergence" and len(ys) > 200:  # a moving average of rounds
                    w = max(1, len(ys) // 100)
                    ys = np.convolve(ys, np.ones(w) / w, mode="valid")
                    xs = xs[w - 1:]
                ci = np.array([np.nan if a[metric]["ci95"] is None else a[metric]["ci95"]
                               for a in pts])
                policy, group = pts[0].get("policy") or s, pts[0].get("group") or ""
                style = {"linestyle": _POLICY_STYLE.get(policy, "-"),
                         "color": colors.get(group, _REF_COLOR.get(policy))}
                ax.plot(xs, ys, marker=_POLICY_MARKER.get(policy, "o") if len(xs) < 20
                        else None, label=s, **style)
                if len(ci) == len(ys) and np.isfinite(ci).any():
                    ax.fill_between(xs, ys - np.nan_to_num(ci), ys + np.nan_to_num(ci),
                                    alpha=0.15, color=style["color"])
            ax.set_xlabel(xlabel)
            ax.legend(fontsize=7, ncol=2)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0, 0].set_title(f"{title} (budget: {budget})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _bars(ax, aggregates: list[dict], metric: str) -> None:
    """Configurations along the axis, one bar per policy, 95 % intervals over seeds (over
    episodes where one seed: see the JSON's paired differences)."""
    groups = list(dict.fromkeys(a.get("group") or a["series"] for a in aggregates))
    policies = list(dict.fromkeys(a.get("policy") or a["series"] for a in aggregates))
    width = 0.8 / max(len(policies), 1)
    tops: list[float] = []
    for j, pol in enumerate(policies):
        xs, ys, es = [], [], []
        for i, g in enumerate(groups):
            a = next((a for a in aggregates if (a.get("group") or a["series"]) == g
                      and (a.get("policy") or a["series"]) == pol and metric in a), None)
            if a is not None:
                xs.append(i + (j - (len(policies) - 1) / 2) * width)
                ys.append(a[metric]["mean"])
                es.append(a[metric]["ci95"] or 0.0)
        ax.bar(xs, ys, width, yerr=es, capsize=2, label=pol)
        tops += ys
    if metric == "energy_j" and tops:  # energies differ by a few %: not from zero
        ax.set_ylim(0.95 * min(tops), 1.02 * max(tops))
    ax.set_xticks(range(len(groups)), groups, rotation=25, ha="right", fontsize=7)
    ax.legend(fontsize=7)


def plot_training(figure: str, points: list[Point], results: dict[str, dict],
                  path: Path) -> None:
    """Every trained point's training return per round (with exploration): where the
    curves are flat is where the evaluated policies were taken."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for p in points:
        curve = results[p.point_id].get("train_curve")
        if not curve:
            continue
        ax = axes[0 if p.algo != "ppo-batched" else 1]
        r = np.array([c["reward"] for c in curve])
        w = max(1, len(r) // 20)
        ax.plot(np.arange(w - 1, len(r)), np.convolve(r, np.ones(w) / w, mode="valid"),
                lw=0.8, label=f"{p.series} x={p.x}" if p.x is not None else p.series)
    for ax, name in zip(axes, ("D-DQN", "PPO-batched")):
        ax.set_title(f"{FIGURE_TITLES[figure][0]}: {name} training")
        ax.set_xlabel("training round")
        ax.set_ylabel("return per episode (exploring)")
        ax.grid(alpha=0.3)
        if 0 < len(ax.lines) <= 12:
            ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
