"""``uavris compare``: learned controllers against references and ceilings, resumably.

The headline experiment of issue #13. For one scenario it

1. trains every learner (``ddqn``, ``ddqn-tuned``, SB3 ``ppo``, ``ppo-batched``, ...) for
   each seed in ``OUT/runs/ALGO-seedN/`` (``uavris train`` run directories; a second
   call continues each run from its checkpoint up to ``--rounds``, so a budget may span
   sittings; every learner trains at ``--num-envs``: ``ppo-batched`` is meant for
   hundreds of worlds, and ``scripts/ppo_batched_runs.py`` trains its committed runs
   at B = 1,024);
2. writes a small copy of each trained run, without its replay memory, to
   ``CHECKPOINTS/ALGO-seedN/`` (default OUT/checkpoints; ``checkpoint.pt``,
   ``config.json``, ``metrics.csv``, or SB3's ``ppo.zip``): ``uavris eval --checkpoint``
   reads it, and where ``OUT/runs/ALGO-seedN`` is missing (a fresh clone holds only the
   committed copies) the run continues from it, with an empty replay (not bit-identical
   to an unbroken run; said in its config);
3. evaluates every trained policy greedily, and every reference (``static``, ``weakest``,
   ``greedy``) and ceiling (``causal``, ``oracle``), on the same held-out seed
   (``--eval-seed``, never a training seed), into ``OUT/eval/NAME/eval.json``;
4. writes ``OUT/table.csv`` (one row per policy and seed), ``OUT/summary.json`` (per
   policy: mean and 95 % interval), ``OUT/table.md``, ``OUT/learning_curves.png`` (return
   and satisfied fraction against environment episodes, Fig. 6 redrawn) and
   ``OUT/trajectories.png`` (where the UAV flies, for a learned policy and the heuristic);
5. runs the comparison protocol (``protocol.py``) on every learner's copy: the best
   constant action, the heuristics and a planner in *that learner's own* action space,
   paired differences over the same evaluation episodes, and the state ablation;
   ``OUT/protocol.json`` and ``OUT/protocol.md``. That table is the one a claim about a
   learner rests on; ``--protocol-only`` runs it alone on committed copies.

The references of steps 3-4 (``static``, ``weakest``, ``greedy``, ``causal``,
``oracle``) keep the scenario's own action space (compass moves, delta powers), not a
learner's, so they are not like for like with ``ddqn-tuned`` or PPO. Intervals there: for
a learner, over its training seeds (each seed's value is its evaluation mean); for a
reference or ceiling, over the evaluation rounds. A round is ``--num-envs`` parallel
environment episodes. Training seeds whose environment streams overlap are refused
(``check_training_seeds``): the default seeds are 0, 1000, 2000.
"""

from __future__ import annotations

import csv
import json
import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np
from uavris_common.algorithms import LEARNERS

from . import episodes
from .episodes import check_disjoint_streams
from .freshness import stamp
from .protocol import ProtocolSettings, judge, protocol_markdown
from .stats import mean_ci

__all__ = ["REFERENCES", "compare", "main", "slim_checkpoint", "summarise_existing"]

REFERENCES = ("static", "weakest", "greedy", "random")
PPO = "ppo"
LEARNED = (*LEARNERS, PPO)  # the registry's learners and SB3's PPO
HEADLINE = ("mean_return", "mean_energy_j", "satisfied_fraction")
# spaced so that no two runs share an environment stream at up to 1,000 rows
DEFAULT_SEEDS = (0, 1000, 2000)
DEFAULT_ALGOS = ("ddqn", "ddqn-tuned", PPO, "static", "weakest", "greedy", "causal", "oracle")


def slim_checkpoint(run_dir: Path, dest: Path) -> Path:
    """Copy a run's checkpoint without its replay memory (and its config and metrics)."""
    import torch

    from .replay import ReplayBuffer
    from .run_files import CHECKPOINT_NAME, CONFIG_NAME, METRICS_NAME, atomic_write_bytes

    src = Path(run_dir) / CHECKPOINT_NAME
    raw = torch.load(src, map_location="cpu", weights_only=True)
    policy = raw["agent"]["policy"]
    if isinstance(policy, dict) and "replay" in policy:
        empty = ReplayBuffer(int(policy["replay"]["capacity"]), int(policy["replay"]["obs_dim"]),
                             int(policy["replay"]["n_branches"]))
        policy["replay"] = empty.state_dict()
        policy["pending"] = []
    if isinstance(policy, dict) and policy.get("kind") == "ppo":
        # PPO's partly filled rollout (up to rollout_steps x B observations)
        policy["rollout"], policy["last_next_obs"] = {}, None
    dest.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(dest / CHECKPOINT_NAME, lambda f: torch.save(raw, f))
    config = json.loads((Path(run_dir) / CONFIG_NAME).read_text())
    config["slim_copy_of"] = str(run_dir)
    config["note"] = ("replay memory (PPO: the open rollout) left out to keep the file small: "
                      "evaluation is exact, --resume continues with it empty")
    (dest / CONFIG_NAME).write_text(json.dumps(config, indent=2) + "\n")
    shutil.copyfile(Path(run_dir) / METRICS_NAME, dest / METRICS_NAME)
    return dest


# -- one policy -------------------------------------------------------------------------


def _adopt_slim(run_dir: Path, slim_dir: Path, files: tuple[str, ...]) -> None:
    """Start a missing run directory from its slim copy (a later sitting on a fresh clone,
    where only the committed copies exist): the run then continues from there."""
    if run_dir.exists() or not all((slim_dir / f).is_file() for f in files):
        return
    run_dir.mkdir(parents=True)
    for f in files:
        shutil.copyfile(slim_dir / f, run_dir / f)


def _train_learner(algo: str, scenario, seed: int, rounds: int, run_dir: Path, num_envs: int,
                   overrides: dict, options: dict, progress: bool, slim_dir: Path) -> None:
    from .run_files import CHECKPOINT_NAME, CONFIG_NAME, METRICS_NAME, load_checkpoint
    from .train import train

    _adopt_slim(run_dir, slim_dir, (CHECKPOINT_NAME, CONFIG_NAME, METRICS_NAME))
    ckpt = run_dir / CHECKPOINT_NAME
    if ckpt.is_file():
        if int(load_checkpoint(ckpt)["episodes_done"]) >= rounds:
            return
        train(None, episodes=rounds, out_dir=run_dir, resume=True, progress=progress,
              checkpoint_every=25)
    else:
        train(scenario, algo, rounds, seed, run_dir, num_envs=num_envs, options=options or None,
              overrides=overrides or None, progress=progress, checkpoint_every=25, force=True)


def _rollout_eval(policy_factory, scenario, algo: str, rounds: int, eval_seed: int,
                  num_envs: int, overrides: dict) -> dict[str, Any]:
    """Evaluate a policy built by ``policy_factory(sim_run, spec)`` (None: make_policy)."""
    from uavris_common.algorithms import algo_scenario_overrides
    from uavris_common.config import load_scenario
    from uavris_sim.runner import SimRun

    from .learner import AgentRun
    from .train import _eval_headline, drive

    base = load_scenario(scenario, overrides or None)
    auto = algo_scenario_overrides(algo, overrides, base=base) if algo in REFERENCES else {}
    sc = load_scenario(scenario, {**overrides, **auto} or None)
    sim = SimRun(sc, num_envs, eval_seed, rounds)
    agent = AgentRun(sim.spec(), algo if algo in REFERENCES else "static", {}, 0,
                     learn=False, explore=False)
    if policy_factory is not None:
        agent.policy = policy_factory(sim, sim.spec())
        agent._needs_info = bool(getattr(agent.policy, "needs_info", False))
    drive(sim, agent, sim.start())
    return {"algo": algo, "episodes": rounds, "seed": eval_seed, "num_envs": num_envs,
            "scenario_name": sc.name, "scenario_hash": sc.stable_hash(),
            **_eval_headline(agent.metrics, num_envs), "metrics": agent.metrics}


def _write_eval(dest: Path, result: dict[str, Any]) -> dict[str, Any]:
    dest.mkdir(parents=True, exist_ok=True)
    body = {k: v for k, v in result.items() if k != "metrics"} | stamp()
    (dest / "eval.json").write_text(json.dumps(body, indent=2) + "\n")
    return body


# -- the experiment -----------------------------------------------------------------------


def compare(scenario: str, algos=DEFAULT_ALGOS, seeds=DEFAULT_SEEDS, rounds: int = 100,
            eval_rounds: int = 4, eval_seed: int = 12345, out: str | Path = "out/compare",
            num_envs: int = 16, overrides: dict[str, Any] | None = None,
            options: dict[str, dict[str, Any]] | None = None, ceiling_samples: int = 4,
            progress: bool = True, plots: bool = True,
            checkpoints: str | Path | None = None,
            protocol: ProtocolSettings | bool | None = None) -> dict[str, Any]:
    """Run (or continue) the comparison; returns the summary (also in OUT/summary.json).

    ``checkpoints``: where the slim copies go (default OUT/checkpoints); a run whose
    directory under OUT/runs is missing continues from its copy there. ``protocol``:
    the settings of the comparison protocol run at the end (``protocol.judge``: best
    constant, heuristics and planner in each learner's own action space, paired
    differences, state ablation; OUT/protocol.json and .md); None: its defaults with
    this call's evaluation seed, rounds and batch; False: no protocol."""
    from uavris_common.algorithms import ALGORITHMS

    from .ceilings import CEILINGS, CeilingPolicy

    out = Path(out)
    ckpt_root = out / "checkpoints" if checkpoints is None else Path(checkpoints)
    overrides = dict(overrides or {})
    options = dict(options or {})
    allowed = set(ALGORITHMS) | {PPO} | set(CEILINGS)
    bad = [a for a in algos if a not in allowed]
    if bad:
        raise ValueError(f"unknown algo(s) {', '.join(bad)}; allowed: {', '.join(sorted(allowed))}")
    if eval_seed in seeds:
        raise ValueError(f"eval_seed {eval_seed} is a training seed; evaluation must be held out")
    settings = protocol if isinstance(protocol, ProtocolSettings) else ProtocolSettings(eval_seed=eval_seed, eval_rounds=eval_rounds,
                                            num_envs=num_envs)
    if any(a in LEARNED for a in algos):
        check_training_seeds(seeds, num_envs, eval_seed, settings.selection_seed)
    rows: list[dict[str, Any]] = []
    for algo in algos:
        if algo in LEARNED:
            for seed in seeds:
                name = f"{algo}-seed{seed}"
                rows.append(_learner_row(algo, name, scenario, seed, rounds, eval_rounds,
                                         eval_seed, out, num_envs, overrides,
                                         options.get(algo, {}), progress, ckpt_root / name))
        else:
            if algo in CEILINGS:
                def factory(sim, spec, kind=algo):
                    return CeilingPolicy(kind, sim, spec, samples=ceiling_samples, seed=eval_seed)
                res = _rollout_eval(factory, scenario, "weakest", eval_rounds, eval_seed,
                                    num_envs, {**overrides, "ris.mode": "aligned"})
                res["algo"] = algo
            else:
                res = _rollout_eval(None, scenario, algo, eval_rounds, eval_seed, num_envs,
                                    overrides)
            body = _write_eval(out / "eval" / algo, res)
            rows.append({"policy": algo, "seed": "", **{k: body[k] for k in HEADLINE},
                         **{k + "_ci95": body[k + "_ci95"] for k in HEADLINE},
                         "train_env_episodes": 0, "eval_rounds": eval_rounds,
                         "rounds": [m["reward"] for m in res["metrics"]]})
        _write_table(out, rows)
        # the summary as it stands after every policy: an interrupted sitting keeps it
        summary = _summarise(rows, scenario, rounds, num_envs, eval_rounds, eval_seed, seeds)
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        (out / "table.md").write_text(_markdown(summary) + "\n")
    if plots:
        _plot_curves(out, [a for a in algos if a in LEARNED], seeds, summary)
        _plot_trajectories(out, scenario, algos, seeds, eval_seed, overrides)
    learners = [a for a in algos if a in LEARNED]
    if learners and protocol is not False:
        result = run_protocol(scenario, learners, seeds, ckpt_root, settings, out, progress)
        # the table a claim rests on goes with the others
        with (out / "table.md").open("a") as f:
            f.write("\n## The comparison protocol\n\n" + protocol_markdown(result) + "\n")
    return summary


def check_training_seeds(seeds, num_envs: int, eval_seed: int, selection_seed: int) -> None:
    """ValueError when two training seeds, or a training seed and the evaluation or
    selection seed, share environment streams (``episodes.check_disjoint_streams``)."""
    named = {f"training seed {s}": int(s) for s in seeds}
    named["evaluation seed"] = int(eval_seed)
    named["selection seed"] = int(selection_seed)
    if len(named) != len(seeds) + 2:
        raise ValueError(f"training seeds must be distinct, got {list(seeds)}")
    check_disjoint_streams(named, num_envs)


def shared_streams(seeds, num_envs: int) -> list[str]:
    """Which pairs of training seeds share environment streams, in words (for a note on
    runs trained before the check existed)."""
    return [f"training seeds {a} and {b} share {n} of {num_envs} streams"
            for a, b, n in episodes.shared_streams({s: int(s) for s in seeds}, num_envs)]


def run_protocol(scenario: str, learners, seeds, ckpt_root: Path, settings: ProtocolSettings,
                 out: Path, progress: bool = True) -> dict[str, Any]:
    """The protocol over every learner run copy ``CHECKPOINTS/ALGO-seedN`` that exists
    (each seed its own row); OUT/protocol.json, OUT/protocol.md."""
    run_dirs = {}
    for algo in learners:
        for seed in seeds:
            d = Path(ckpt_root) / f"{algo}-seed{seed}"
            if (d / "checkpoint.pt").is_file() or (d / "ppo.zip").is_file():
                run_dirs[f"{algo}-seed{seed}"] = d
    if not run_dirs:
        raise ValueError(f"no learner runs under {ckpt_root} for {', '.join(learners)} and "
                         f"seeds {', '.join(map(str, seeds))}")
    notes = shared_streams(seeds, settings.num_envs)
    if notes:
        notes = ["; ".join(notes) + ": those seeds are not independent replicates (trained "
                 "before compare refused it), so their rows are shown apart and never pooled"]
    return judge(scenario, run_dirs, settings, out=out, progress=progress, notes=notes)


def summarise_existing(scenario: str, algos=DEFAULT_ALGOS, seeds=(0, 1, 2), rounds: int = 100,
                       eval_rounds: int = 4, eval_seed: int = 12345,
                       out: str | Path = "out/compare", num_envs: int = 16,
                       overrides: dict[str, Any] | None = None, plots: bool = True,
                       warn=None) -> dict[str, Any]:
    """The table, summary and plots from the evaluations already in ``OUT/eval`` (nothing is
    trained or evaluated): for a sitting that ended before every policy was done, or to
    redraw. A learner seed counts only if its evaluation is of a run trained for exactly
    ``rounds`` rounds, and a policy only if it was evaluated on ``eval_seed`` for
    ``eval_rounds`` rounds; what is left out is named through ``warn``."""
    out = Path(out)
    warn = warn or (lambda msg: None)
    rows: list[dict[str, Any]] = []
    for algo in algos:
        names = [(f"{algo}-seed{s}", s) for s in seeds] if algo in LEARNED else [(algo, "")]
        for name, seed in names:
            path = out / "eval" / name / "eval.json"
            if not path.is_file():
                warn(f"{name}: no evaluation in {path.parent}, left out")
                continue
            body = json.loads(path.read_text())
            # (an SB3 evaluation written before it said its budget has no trained_episodes)
            if (body.get("seed") != eval_seed or body.get("episodes") != eval_rounds
                    or (seed != "" and body.get("trained_episodes", rounds) != rounds)):
                warn(f"{name}: evaluated with another budget or seed, left out")
                continue
            rows.append({"policy": algo, "seed": seed, **{k: body[k] for k in HEADLINE},
                         **{k + "_ci95": body[k + "_ci95"] for k in HEADLINE},
                         "train_env_episodes": rounds * num_envs if seed != "" else 0,
                         "eval_rounds": eval_rounds, "rounds": []})
    if not rows:
        raise ValueError(f"no evaluations to summarise in {out / 'eval'}")
    _write_table(out, rows)
    summary = _summarise(rows, scenario, rounds, num_envs, eval_rounds, eval_seed, seeds)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    text = _markdown(summary) + "\n"
    if (out / "protocol.json").is_file():  # the protocol's table, as compare appends it
        text += ("\n## The comparison protocol\n\n"
                 + protocol_markdown(json.loads((out / "protocol.json").read_text())) + "\n")
    (out / "table.md").write_text(text)
    if plots:
        present = list(dict.fromkeys(r["policy"] for r in rows))
        _plot_curves(out, [a for a in present if a in LEARNED], seeds, summary)
        _plot_trajectories(out, scenario, present, seeds, eval_seed, dict(overrides or {}))
    return summary


def _learner_row(algo, name, scenario, seed, rounds, eval_rounds, eval_seed, out, num_envs,
                 overrides, options, progress, slim_dir: Path) -> dict[str, Any]:
    run_dir = out / "runs" / name
    if algo == PPO:
        from uavris_common.algorithms import algo_scenario_overrides

        # the same environment as ddqn-tuned (closed-form RIS): a like-for-like reference
        from uavris_common.config import load_scenario

        from .sb3_adapter import SB3Policy, train_ppo

        base = load_scenario(scenario, overrides or None)
        env_overrides = {**overrides,
                         **algo_scenario_overrides("ddqn-tuned", overrides, base=base)}
        _adopt_slim(run_dir, slim_dir, ("ppo.zip",))
        model = train_ppo(scenario, rounds, seed, run_dir, num_envs=num_envs,
                          overrides=env_overrides, options=options, resume=True)
        write_ppo_config(run_dir, scenario, env_overrides, seed, rounds, num_envs, options)
        slim_dir.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(run_dir / "ppo.zip", slim_dir / "ppo.zip")  # SB3's file: no replay
        shutil.copyfile(run_dir / "config.json", slim_dir / "config.json")
        if (run_dir / "metrics.csv").is_file():  # the per-round curve (runs since #22)
            shutil.copyfile(run_dir / "metrics.csv", slim_dir / "metrics.csv")
        res = _rollout_eval(lambda sim, spec: SB3Policy(model, spec["action_nvec"]),
                            scenario, "static", eval_rounds, eval_seed, num_envs, env_overrides)
        res["algo"] = PPO
        res["trained_episodes"] = rounds  # train_ppo trains to exactly `rounds` rounds
        body = _write_eval(out / "eval" / name, res)
    else:
        from .train import evaluate

        _train_learner(algo, scenario, seed, rounds, run_dir, num_envs, overrides, options,
                       progress, slim_dir)
        slim_checkpoint(run_dir, slim_dir)
        result = evaluate(run_dir, eval_rounds, eval_seed, out_dir=out / "eval" / name,
                          force=True)
        body = result.config
    return {"policy": algo, "seed": seed, **{k: body[k] for k in HEADLINE},
            **{k + "_ci95": body[k + "_ci95"] for k in HEADLINE},
            "train_env_episodes": rounds * num_envs, "eval_rounds": eval_rounds, "rounds": []}


def write_ppo_config(run_dir: Path, scenario, env_overrides: dict, seed: int, rounds: int,
                     num_envs: int, options: dict | None) -> Path:
    """config.json beside an SB3 ``ppo.zip``: the environment it was trained in, so that
    ``uavris eval --checkpoint DIR`` and the protocol can play it."""
    from uavris_common.config import load_scenario

    from .actors import PPO_CONFIG_KIND
    from .sb3_adapter import PPO_DEFAULTS

    sc = load_scenario(scenario, env_overrides or None)
    body = {"algo": "ppo", "kind": PPO_CONFIG_KIND, "seed": int(seed), "episodes": int(rounds),
            "num_envs": int(num_envs), "options": {**PPO_DEFAULTS, **(options or {})},
            "overrides": dict(env_overrides), "scenario_name": sc.name,
            "scenario_hash": sc.stable_hash(), "scenario": sc.model_dump(mode="json"),
            **stamp()}
    path = Path(run_dir) / "config.json"
    path.write_text(json.dumps(body, indent=2) + "\n")
    return path


def _write_table(out: Path, rows: list[dict[str, Any]]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    cols = ["policy", "seed", *HEADLINE, *(k + "_ci95" for k in HEADLINE),
            "train_env_episodes", "eval_rounds", "physics_version"]
    tmp = out / "table.csv.tmp"
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        w.writerows(row | stamp() for row in rows)
    tmp.replace(out / "table.csv")


def _summarise(rows, scenario, rounds, num_envs, eval_rounds, eval_seed, seeds) -> dict:
    policies: dict[str, Any] = {}
    for name in dict.fromkeys(r["policy"] for r in rows):
        mine = [r for r in rows if r["policy"] == name]
        entry: dict[str, Any] = {"seeds": [r["seed"] for r in mine if r["seed"] != ""]}
        for key in HEADLINE:
            if entry["seeds"]:  # a learner: the interval is over its training seeds
                m, h = mean_ci([r[key] for r in mine])
                entry["interval_over"] = "training seeds"
            else:
                m, h = mine[0][key], mine[0][key + "_ci95"]
                entry["interval_over"] = "evaluation rounds"
            entry[key] = m
            entry[key + "_ci95"] = h
        entry["per_seed_return"] = [r["mean_return"] for r in mine] if entry["seeds"] else None
        policies[name] = entry
    ref = policies.get("static")
    ceiling = policies.get("causal")
    if ref and ceiling:
        gap = ceiling["mean_return"] - ref["mean_return"]
        for entry in policies.values():
            entry["gap_closed_static_to_causal"] = (
                (entry["mean_return"] - ref["mean_return"]) / gap if gap else None)
    return {"scenario": scenario, "train_rounds": rounds, "num_envs": num_envs,
            "train_env_episodes": rounds * num_envs, "training_seeds": list(seeds),
            "eval_rounds": eval_rounds, "eval_seed": eval_seed, "policies": policies,
            **stamp()}


def _fmt(m, h, spec=".1f", scale=1.0) -> str:
    if m is None or not np.isfinite(m):
        return "n/a"
    s = format(m * scale, spec)
    return s if h is None else f"{s} ± {format(h * scale, spec)}"


def _markdown(summary: dict) -> str:
    lines = [f"Scenario `{summary['scenario']}`: {summary['train_env_episodes']:,} training "
             f"environment episodes per learner and seed ({summary['train_rounds']} rounds x "
             f"{summary['num_envs']}); evaluated greedily on seed {summary['eval_seed']} "
             f"({summary['eval_rounds']} rounds x {summary['num_envs']} episodes).", "",
             "| policy | mean return | energy per episode (J) | satisfied | gap closed "
             "(static -> causal) | interval over |", "|---|---|---|---|---|---|"]
    for name, e in summary["policies"].items():
        gap = e.get("gap_closed_static_to_causal")
        lines.append(
            f"| {name} | {_fmt(e['mean_return'], e['mean_return_ci95'])} | "
            f"{_fmt(e['mean_energy_j'], e['mean_energy_j_ci95'], '.0f')} | "
            f"{_fmt(e['satisfied_fraction'], e['satisfied_fraction_ci95'], '.1f', 100)} % | "
            f"{'n/a' if gap is None else format(gap, '.2f')} | {e['interval_over']} |")
    return "\n".join(lines)


# -- plots --------------------------------------------------------------------------------


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _plot_curves(out: Path, learners, seeds, summary) -> None:
    from .run_files import read_metrics

    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for algo in learners:
        curves = []
        for seed in seeds:
            path = out / "runs" / f"{algo}-seed{seed}" / "metrics.csv"
            if path.is_file():
                curves.append(read_metrics(path))
        if not curves:
            continue
        n = min(len(c) for c in curves)
        if n == 0:
            continue
        env_eps = np.array([c[i]["env_steps"] for i in range(n) for c in curves[:1]])
        env_eps = env_eps / float(curves[0][0]["env_steps"]) * summary["num_envs"]
        for ax, key, scale in ((axes[0], "reward", 1.0), (axes[1], "satisfied_fraction", 100)):
            y = np.array([[c[i][key] for i in range(n)] for c in curves], dtype=float) * scale
            w = max(1, n // 25)
            mean = np.convolve(y.mean(axis=0), np.ones(w) / w, mode="valid")
            ax.plot(env_eps[w - 1:], mean, label=f"{algo} ({len(curves)} seeds)")
    # the references as dashed lines, each its own colour (after the learners' C0..C4)
    for i, name in enumerate(("static", "weakest", "greedy", "causal", "oracle")):
        e = summary["policies"].get(name)
        if e:
            colour = f"C{5 + i}"
            axes[0].axhline(e["mean_return"], ls="--", lw=1, color=colour,
                            label=f"{name} (eval)")
            axes[1].axhline(100 * e["satisfied_fraction"], ls="--", lw=1, color=colour)
    axes[0].set_ylabel("episode return (training, with exploration)")
    axes[1].set_ylabel("satisfied user-slots (%)")
    for ax in axes:
        ax.set_xlabel("environment episodes")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="lower right")
    fig.suptitle(f"Learning on {summary['scenario']} (moving mean over ~4 % of the run)")
    fig.tight_layout()
    fig.savefig(out / "learning_curves.png", dpi=110)
    plt.close(fig)


def _plot_trajectories(out: Path, scenario, algos, seeds, eval_seed, overrides) -> None:
    """UAV and user paths in the first evaluation episodes: does the policy follow users?"""
    from uavris_common.algorithms import algo_scenario_overrides
    from uavris_common.config import load_scenario
    from uavris_sim.runner import SimRun

    from .learner import AgentRun
    from .run_files import load_checkpoint

    shown = [a for a in ("ddqn-tuned", "ddqn", "weakest") if a in algos]
    if not shown:
        return
    plt = _plt()
    rows_shown = 3
    fig, axes = plt.subplots(len(shown), rows_shown, figsize=(4 * rows_shown, 4 * len(shown)),
                             squeeze=False)
    for i, algo in enumerate(shown):
        if algo == "weakest":
            sc = load_scenario(scenario, {**overrides, **algo_scenario_overrides(algo, overrides)})
            sim = SimRun(sc, rows_shown, eval_seed, 1)
            agent = AgentRun(sim.spec(), algo, {}, 0, learn=False, explore=False)
        else:
            ckpt_dir = out / "runs" / f"{algo}-seed{seeds[0]}"
            if not (ckpt_dir / "checkpoint.pt").is_file():
                continue
            ckpt = load_checkpoint(ckpt_dir)
            from .run_files import checkpoint_scenario

            sc = checkpoint_scenario(ckpt)
            sim = SimRun(sc, rows_shown, eval_seed, 1)
            agent = AgentRun(sim.spec(), algo, ckpt["options"], int(ckpt["seed"]), learn=False,
                             explore=False)
            agent.policy.load_state_dict(ckpt["agent"]["policy"])
        uav, users = [], []
        rec = sim.start()
        while rec is not None:
            uav.append(np.asarray(rec.info["uav_position_m"])[:, :2].copy())
            users.append(np.asarray(rec.info["user_positions_m"]).copy())
            actions = agent.on_record(rec)
            rec = None if actions is None else sim.advance(actions)
        uav, users = np.stack(uav), np.stack(users)  # (T, B, 2), (T, B, K, 2)
        # how near the UAV keeps to some user: a number next to the picture
        nearest_m = np.linalg.norm(users - uav[:, :, None, :], axis=-1).min(axis=-1)
        area = sc.area
        for j in range(rows_shown):
            ax = axes[i, j]
            for k in range(users.shape[2]):
                ax.plot(users[:, j, k, 0], users[:, j, k, 1], lw=1, color="0.6")
                ax.plot(*users[-1, j, k], "o", color="0.4", ms=4)
            ax.plot(uav[:, j, 0], uav[:, j, 1], lw=1.6, color="C3")
            ax.plot(*uav[0, j], "s", color="C3", ms=5)
            ax.set_xlim(area.x_min_m, area.x_max_m)
            ax.set_ylim(area.y_min_m, area.y_max_m)
            ax.set_aspect("equal")
            ax.set_title(f"{algo}, episode row {j}: nearest user "
                         f"{nearest_m[:, j].mean():.0f} m on average", fontsize=9)
    fig.suptitle("UAV path (red, square = start) and users (grey, dot = end), held-out seed")
    fig.tight_layout()
    fig.savefig(out / "trajectories.png", dpi=100)
    plt.close(fig)


# -- CLI ------------------------------------------------------------------------------------


def _csv_list(text: str, kind=str) -> list:
    return [kind(x) for x in text.split(",") if x.strip()]


def main(argv: list[str] | None = None) -> int:
    from .cli import _fail, _parse_assignments, _Parser, _UsageError

    ap = _Parser(prog="uavris compare", description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--algos", default=",".join(DEFAULT_ALGOS))
    ap.add_argument("--seeds", default=",".join(map(str, DEFAULT_SEEDS)),
                    help="training seeds, comma separated; runs whose environment streams "
                         "overlap (row i of seed s plays stream s + i) are refused")
    ap.add_argument("--rounds", type=int, default=100, help="training rounds per learner")
    ap.add_argument("--eval-rounds", type=int, default=4)
    ap.add_argument("--eval-seed", type=int, default=12345)
    ap.add_argument("--num-envs", type=int, default=16)
    ap.add_argument("--ceiling-samples", type=int, default=4)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--out", required=True)
    ap.add_argument("--checkpoints", default=None,
                    help="where the small run copies go (default OUT/checkpoints)")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--summarise-only", action="store_true",
                    help="only rebuild the table, summary and plots from OUT/eval")
    ap.add_argument("--selection-seed", type=int, default=ProtocolSettings.selection_seed,
                    help="seed the best constant action is selected on (not a training or "
                         "the evaluation seed)")
    ap.add_argument("--selection-rounds", type=int, default=ProtocolSettings.selection_rounds)
    ap.add_argument("--planner-horizon", type=int, default=ProtocolSettings.planner_horizon)
    ap.add_argument("--planner-samples", type=int, default=ProtocolSettings.planner_samples)
    ap.add_argument("--protocol-only", action="store_true",
                    help="only run the comparison protocol on the learner runs under "
                         "--checkpoints (nothing is trained; the committed runs)")
    ap.add_argument("--no-protocol", action="store_true",
                    help="skip the comparison protocol at the end")
    try:
        args = ap.parse_args(argv)
    except _UsageError as exc:
        return _fail("uavris compare", str(exc))
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    try:
        if args.rounds < 1 or args.eval_rounds < 1 or args.num_envs < 1:
            raise ValueError("--rounds, --eval-rounds and --num-envs must be >= 1")
        overrides = _parse_assignments(args.set, "--set")
        import torch

        torch.set_num_threads(1)
        settings = ProtocolSettings(
            eval_seed=args.eval_seed, eval_rounds=args.eval_rounds,
            selection_seed=args.selection_seed, selection_rounds=args.selection_rounds,
            num_envs=args.num_envs, planner_horizon=args.planner_horizon,
            planner_samples=args.planner_samples)
        settings.check()
        if args.protocol_only:
            ckpt_root = Path(args.checkpoints or Path(args.out) / "checkpoints")
            learners = [a for a in _csv_list(args.algos) if a in LEARNED]
            result = run_protocol(args.scenario, learners, _csv_list(args.seeds, int),
                                  ckpt_root, settings, Path(args.out),
                                  progress=not args.no_progress)
            print(protocol_markdown(result))
            return 0
        if args.summarise_only:
            summary = summarise_existing(
                args.scenario, _csv_list(args.algos), _csv_list(args.seeds, int), args.rounds,
                args.eval_rounds, args.eval_seed, args.out, args.num_envs, overrides,
                plots=not args.no_plots,
                warn=lambda msg: print(f"uavris compare: {msg}", file=sys.stderr))
            print(_markdown(summary))
            return 0
        summary = compare(args.scenario, _csv_list(args.algos), _csv_list(args.seeds, int),
                          args.rounds, args.eval_rounds, args.eval_seed, args.out,
                          args.num_envs, overrides, ceiling_samples=args.ceiling_samples,
                          progress=not args.no_progress, plots=not args.no_plots,
                          checkpoints=args.checkpoints,
                          protocol=False if args.no_protocol else settings)
    except (ValueError, _UsageError) as exc:
        return _fail("uavris compare", str(exc))
    print(_markdown(summary))
    protocol_md = Path(args.out) / "protocol.md"
    if not args.no_protocol and protocol_md.is_file():
        print("\n" + protocol_md.read_text(), end="")
    return 0
