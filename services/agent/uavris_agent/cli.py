"""``uavris train`` and ``uavris eval``: thin argparse shells around train.py.

Bad input (unknown algo or scenario, invalid override or option, missing or corrupt
checkpoint, a non-empty output folder without --force) prints one line on stderr
naming the problem and returns exit code 2; nothing of an existing run is touched.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

__all__ = ["train_main", "eval_main"]


class _UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    """argparse that reports errors as one line (no usage dump) and never exits itself."""

    def error(self, message: str):  # noqa: D401 - argparse hook
        raise _UsageError(message)


def _fail(prog: str, message: str) -> int:
    print(f"{prog}: error: {message}", file=sys.stderr)
    return 2


def _parse_assignments(items: list[str] | None, flag: str) -> dict[str, Any]:
    """['a.b=1', 'c=[1, 2]'] -> {'a.b': 1, 'c': [1, 2]}; values parsed as YAML."""
    import yaml

    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise _UsageError(f"{flag} needs KEY=VALUE, got {item!r}")
        try:
            out[key] = yaml.safe_load(text) if text.strip() else None
        except yaml.YAMLError as exc:
            first = str(exc).splitlines()[0]
            raise _UsageError(f"{flag} {key}: value {text!r} is not valid YAML ({first})")
    return out


def _fmt(x: float, spec: str = ".4g") -> str:
    return "nan" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def _set_threads(n: int | None) -> None:
    if n is not None:
        import torch

        torch.set_num_threads(n)


def _train_parser() -> _Parser:
    p = _Parser(
        prog="uavris train",
        description="Train an agent in-process on a scenario (D-DQN of Algorithm 1 or a "
        "baseline) and write config.json, metrics.csv, checkpoint.pt, learning_curve.png "
        "(and with --log-episodes the MCAP episode logs).",
    )
    p.add_argument("--scenario", help="packaged scenario name or scenario file (YAML/JSON/TOML)")
    from uavris_common.algorithms import ALGORITHMS

    p.add_argument("--algo", help=" | ".join(ALGORITHMS))
    p.add_argument("--episodes", type=int, default=None,
                   help="total episodes of the run (with --resume: the new total); "
                   "needed unless --wall-clock or --resume")
    p.add_argument("--wall-clock", type=float, default=None, metavar="SECONDS",
                   help="train for this much wall time (summed over resumed sittings), "
                   "stopping at an episode boundary; --episodes is then a bound")
    from .devices import DEVICE_CHOICES

    p.add_argument("--device", default="auto", metavar="|".join(DEVICE_CHOICES),
                   help="where a torch learner runs (default auto: a CUDA GPU if torch "
                   "sees one); cuda:N picks a GPU")
    p.add_argument("--seed", type=int, default=None, help="seed, integer >= 0 (default 0)")
    p.add_argument("--out", help="run directory (refused if not empty, unless --force)")
    p.add_argument("--num-envs", type=int, default=None, help="batch of worlds B (default 16)")
    p.add_argument("--lr", type=float, default=None,
                   help="learning rate alpha_0 (ddqn: initial, eq. (28); dqn: fixed)")
    p.add_argument("--set", dest="overrides", action="append", metavar="KEY=VALUE",
                   help="scenario override, dotted key, YAML value (repeatable), "
                   "e.g. --set ris.mode=none --set reward.variant=paper")
    p.add_argument("--opt", dest="options", action="append", metavar="KEY=VALUE",
                   help="agent option (DQNConfig / QLearningConfig field, repeatable), "
                   "e.g. --opt optimizer=adam --opt learning_starts=500")
    p.add_argument("--resume", metavar="DIR", help="continue the run in DIR from its checkpoint")
    p.add_argument("--force", action="store_true", help="overwrite the run files in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--checkpoint-every", type=int, default=50, metavar="N",
                   help="episodes between checkpoints (default 50; always at the end)")
    p.add_argument("--threads", type=int, default=None,
                   help="torch CPU threads (default 1, fastest for 50-unit networks; "
                   "ppo-batched: every core)")
    p.add_argument("--log-episodes", action="store_true",
                   help="log episodes to OUT/episodes/NNNNNN.mcap (as a sim node does)")
    from uavris_common.launcher import add_retention_args

    add_retention_args(p)
    return p


def _retention(args: argparse.Namespace):
    """The --log-every / --keep-* choices over the defaults (None: none given)."""
    from uavris_common.retention import RETENTION_KNOBS, EpisodeRetention

    given = {k: getattr(args, k) for k in RETENTION_KNOBS if getattr(args, k) is not None}
    return EpisodeRetention(**given) if given else None


def train_main(argv: list[str] | None = None) -> int:
    prog = "uavris train"
    parser = _train_parser()
    try:
        args = parser.parse_args(argv)
        overrides = _parse_assignments(args.overrides, "--set")
        options = _parse_assignments(args.options, "--opt")
    except _UsageError as exc:
        return _fail(prog, str(exc))
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    if args.lr is not None:
        if "lr" in options or "lr0" in options:
            return _fail(prog, "give the learning rate once (--lr or --opt lr=...)")
        options["lr"] = args.lr
    if args.episodes is None and args.wall_clock is None and not args.resume:
        return _fail(prog, "give --episodes N, --wall-clock SECONDS, or both")
    if args.resume:
        if args.out and args.out != args.resume:
            return _fail(prog, f"--out {args.out!r} differs from --resume {args.resume!r}")
        out = args.resume
    else:
        missing = [f"--{n}" for n in ("scenario", "algo", "out") if getattr(args, n) is None]
        if missing:
            return _fail(prog, f"missing {', '.join(missing)} (needed unless --resume DIR)")
        out = args.out
    if args.threads is not None and args.threads < 1:
        return _fail(prog, f"--threads must be >= 1, got {args.threads}")

    from .train import TrainError, train

    algo = args.algo
    if algo is None and args.resume:
        try:
            algo = json.loads((Path(args.resume) / "config.json").read_text()).get("algo")
        except (OSError, ValueError):
            algo = None
    from .devices import default_threads

    _set_threads(args.threads if args.threads is not None else default_threads(algo))
    try:
        result = train(
            scenario=args.scenario,
            algo=args.algo,
            episodes=args.episodes,
            seed=args.seed,
            out_dir=out,
            num_envs=args.num_envs,
            options=(options or None) if args.resume else options,
            overrides=(overrides or None) if args.resume else overrides,
            resume=bool(args.resume),
            force=args.force,
            progress=not args.no_progress,
            checkpoint_every=args.checkpoint_every,
            log_episodes=args.log_episodes,
            retention=_retention(args),
            wall_clock_s=args.wall_clock,
            device=args.device,
        )
    except (TrainError, ValueError) as exc:
        return _fail(prog, str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
    except OSError as exc:
        return _fail(prog, f"{exc.strerror or exc}: {exc.filename or out}")
    except KeyboardInterrupt:
        more = (f" --episodes {args.episodes}" if args.episodes is not None else "")
        print(f"{prog}: interrupted; continue with: uavris train --resume {out}{more}",
              file=sys.stderr)
        return 130
    s = result.summary
    cfg = result.config
    print(
        f"trained {cfg['algo']} on {cfg['scenario_name']} for {s['episodes']} episodes "
        f"(seed {cfg['seed']}, {cfg['num_envs']} envs); last {min(10, s['episodes'])} episodes: "
        f"reward {_fmt(s['reward'])}, energy {_fmt(s['energy_j'])} J, "
        f"satisfied {_fmt(s['satisfied_fraction'], '.3f')} -> {result.out_dir}"
    )
    return 0


def _eval_parser() -> _Parser:
    p = _Parser(prog="uavris eval",
                description="Run a training checkpoint greedily (no exploration, no learning).")
    p.add_argument("--checkpoint", required=True, help="DIR/checkpoint.pt (or the run DIR)")
    p.add_argument("--episodes", type=int, required=True)
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--out", default=None, help="write metrics.csv and eval.json here")
    p.add_argument("--num-envs", type=int, default=None, help="default: the run's batch")
    p.add_argument("--force", action="store_true", help="overwrite run files in --out")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--threads", type=int, default=1)
    return p


def eval_main(argv: list[str] | None = None) -> int:
    prog = "uavris eval"
    try:
        args = _eval_parser().parse_args(argv)
    except _UsageError as exc:
        return _fail(prog, str(exc))
    except SystemExit as exc:
        return int(exc.code or 0)
    if args.threads < 1:
        return _fail(prog, f"--threads must be >= 1, got {args.threads}")

    from .train import TrainError, evaluate

    _set_threads(args.threads)
    try:
        result = evaluate(args.checkpoint, args.episodes, args.seed, out_dir=args.out,
                          num_envs=args.num_envs, force=args.force,
                          progress=not args.no_progress)
    except (TrainError, ValueError) as exc:
        return _fail(prog, str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
    except OSError as exc:
        return _fail(prog, f"{exc.strerror or exc}: {exc.filename or args.out}")
    s, cfg = result.summary, result.config
    where = f" -> {result.out_dir}" if result.out_dir is not None else ""
    print(
        f"evaluated {cfg['algo']} ({cfg['trained_episodes']} training episodes) on "
        f"{cfg['scenario_name']} for {s['episodes']} episodes (seed {cfg['seed']}): "
        f"reward {_fmt(s['reward'])}, energy {_fmt(s['energy_j'])} J, "
        f"satisfied {_fmt(s['satisfied_fraction'], '.3f')}{where}"
    )
    return 0
