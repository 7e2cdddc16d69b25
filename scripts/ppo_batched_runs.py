"""Train the committed ``ppo-batched`` runs and copy them beside the other learners'.

For each scenario: three seeds at B = 1,024 (0, 2000, 4000: rows 0-1023, 2000-3023,
4000-5023, no shared environment stream) for ``--rounds`` rounds in ddqn-tuned's action
space; on paper-default also three seeds (6000, 8000, 10000) in the paper's own spaces
(controlled RIS phases, compass moves, delta powers, no feedback), where the comparison
protocol finds that the state matters. The runs go to OUT/SCENARIO/runs (resumable),
their slim copies to docs/results/checkpoints/SCENARIO/ppo-batched-seedN; then

    uavris compare --scenario S --protocol-only --algos ddqn-tuned,ppo,ddqn,ppo-batched \\
        --seeds 0,1,2,1000,2000,4000,6000,8000,10000 \\
        --checkpoints docs/results/checkpoints/S --out docs/results/learning/S

judges them with everything else (the command is printed, not run).

The committed paper-space runs were trained to 120 rounds (``--rounds 120`` continues
them: each run resumes from its checkpoint), the others to 40: the curves
(``--plot``, drawn from the copies' metrics.csv into
docs/results/learning/SCENARIO/learning_curves_ppo_batched.png) are flat by then.

Usage: python scripts/ppo_batched_runs.py [--rounds 40] [--out out/ppo-batched] [--plot]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from uavris_agent.compare import slim_checkpoint
from uavris_agent.run_files import CHECKPOINT_NAME, load_checkpoint
from uavris_agent.train import train

ROOT = Path(__file__).resolve().parents[1]
TUNED_SEEDS = (0, 2000, 4000)
PAPER_SEEDS = (6000, 8000, 10000)
PAPER_SPACES = {"ris.mode": "controlled", "uav.move_action": "compass",
                "access.power_action": "delta", "observation.feedback": False}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=40, help="rounds of 1,024 episodes")
    ap.add_argument("--out", default="out/ppo-batched")
    ap.add_argument("--scenarios", default="paper-default,ris-compact")
    ap.add_argument("--plot", action="store_true",
                    help="only draw the committed copies' learning curves")
    args = ap.parse_args()
    if args.plot:
        for scenario in args.scenarios.split(","):
            plot(scenario)
        return
    torch.set_num_threads(2)
    for scenario in args.scenarios.split(","):
        jobs = [(s, {}) for s in TUNED_SEEDS]
        if scenario == "paper-default":
            jobs += [(s, PAPER_SPACES) for s in PAPER_SEEDS]
        for seed, overrides in jobs:
            run = Path(args.out) / scenario / "runs" / f"ppo-batched-seed{seed}"
            ckpt = run / CHECKPOINT_NAME
            if ckpt.is_file() and load_checkpoint(ckpt)["episodes_done"] >= args.rounds:
                pass
            elif ckpt.is_file():
                train(None, episodes=args.rounds, out_dir=run, resume=True, device="cpu")
            else:
                train(scenario, "ppo-batched", args.rounds, seed, run, num_envs=1024,
                      overrides=overrides or None, checkpoint_every=10, device="cpu",
                      force=True)
            slim_checkpoint(run, ROOT / "docs" / "results" / "checkpoints" / scenario
                            / f"ppo-batched-seed{seed}")
        print(f"uavris compare --scenario {scenario} --protocol-only --algos "
              f"ddqn-tuned,ppo,ddqn,ppo-batched --seeds 0,1,2,1000,2000,4000,6000,8000,10000 "
              f"--checkpoints docs/results/checkpoints/{scenario} "
              f"--out docs/results/learning/{scenario}")


def plot(scenario: str) -> None:
    """Training return (with exploration) against environment episodes, per run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from uavris_agent.run_files import read_metrics

    root = ROOT / "docs" / "results" / "checkpoints" / scenario
    fig, ax = plt.subplots(figsize=(7, 4))
    for seed in TUNED_SEEDS + PAPER_SEEDS:
        run = root / f"ppo-batched-seed{seed}"
        if not (run / "metrics.csv").is_file():
            continue
        rows = read_metrics(run / "metrics.csv")
        space = "paper's action space" if seed in PAPER_SEEDS else "ddqn-tuned's action space"
        ax.plot([(r["episode"] + 1) * 1024 for r in rows], [r["reward"] for r in rows],
                label=f"seed {seed}, {space}")
    ax.set_xlabel("environment episodes (1,024 per round)")
    ax.set_ylabel("training return per episode")
    ax.set_title(f"ppo-batched on {scenario} (B = 1,024)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    out = ROOT / "docs" / "results" / "learning" / scenario / "learning_curves_ppo_batched.png"
    fig.savefig(out, dpi=120)
    plt.close(fig)
    print(out)


if __name__ == "__main__":
    main()
