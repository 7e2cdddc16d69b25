"""The committed headline checkpoints reproduce the committed evaluation (issue #13):
``uavris eval --checkpoint docs/results/checkpoints/SCENARIO/ddqn-tuned-seed0 --episodes 4
--seed 12345`` gives the numbers in docs/results/learning/SCENARIO/eval/."""

import json
from pathlib import Path

import pytest
import torch
from uavris_agent.train import evaluate
from uavris_sim import kernels

torch.set_num_threads(1)

ROOT = Path(__file__).resolve().parents[2] / "docs" / "results"


@pytest.mark.parametrize("scenario", ["paper-default", "ris-compact"])
def test_committed_checkpoint_reproduces_its_evaluation(scenario, tmp_path):
    committed = json.loads((ROOT / "learning" / scenario / "eval" / "ddqn-tuned-seed0"
                            / "eval.json").read_text())
    ckpt = ROOT / "checkpoints" / scenario / "ddqn-tuned-seed0"
    # the committed numbers were made by the numpy reference: it gives them again exactly
    with kernels.use("numpy"):
        got = evaluate(ckpt, committed["episodes"], committed["seed"], out_dir=tmp_path).config
    for key in ("mean_return", "mean_energy_j", "satisfied_fraction"):
        # same seed, same weights: the same episodes (float summation order aside)
        assert got[key] == pytest.approx(committed[key], rel=1e-9), key
    assert json.loads((tmp_path / "eval.json").read_text())["mean_return"] == got["mean_return"]
    # the default backend (numba where it imports) differs in the last bits of the channels;
    # a greedy policy may then take another action somewhere: within the interval
    fast = evaluate(ckpt, committed["episodes"], committed["seed"]).config
    for key in ("mean_return", "mean_energy_j", "satisfied_fraction"):
        assert abs(fast[key] - committed[key]) <= committed[key + "_ci95"], key


@pytest.mark.slow  # plays 4 x 16 episodes of four policies per scenario
@pytest.mark.parametrize("scenario", ["paper-default", "ris-compact"])
def test_committed_protocol_rows_reproduce(scenario):
    """docs/results/learning/SCENARIO/protocol.json (``uavris compare --protocol-only``):
    the committed checkpoints, SB3's ppo.zip included, and the best constant give their
    rows again on the evaluation seed, in the environment the table names."""
    from uavris_agent.actors import ConstantActor, load_learner
    from uavris_agent.episodes import play

    result = json.loads((ROOT / "learning" / scenario / "protocol.json").read_text())
    s = result["settings"]
    ev = (s["eval_seed"], s["eval_rounds"], s["num_envs"])
    envs = {e["environment_hash"]: e for e in result["environments"]}
    for label in ("ddqn-tuned-seed0", "ppo-seed0"):
        env, actor, _ = load_learner(ROOT / "checkpoints" / scenario / label, s["num_envs"])
        entry = envs[env.stable_hash()]  # the environment is still the one in the table
        row = entry["rows"][label]
        got = play(env, actor, *ev)[0]
        assert got.episodes == row["episodes"]
        # made with the compiled kernels: another CPU may differ in the last bits of a
        # channel and a greedy policy then act otherwise somewhere, so within the interval
        assert abs(got.returns.mean() - row["mean_return"]) <= row["mean_return_ci95"], label
        best = entry["rows"]["best constant"]
        blind = play(env, ConstantActor(entry["best_constant"]["action"], s["num_envs"]), *ev)[0]
        assert abs(blind.returns.mean() - best["mean_return"]) <= best["mean_return_ci95"]


def test_uavris_eval_reads_a_committed_sb3_run(tmp_path):
    """SB3's ppo.zip with the config.json beside it (its environment) evaluates like any
    other run, and gives the committed evaluation again."""
    from uavris_agent.cli import eval_main

    committed = json.loads((ROOT / "learning" / "paper-default" / "eval" / "ppo-seed0"
                            / "eval.json").read_text())
    run = ROOT / "checkpoints" / "paper-default" / "ppo-seed0"
    assert eval_main(["--checkpoint", str(run), "--episodes", str(committed["episodes"]),
                      "--seed", str(committed["seed"]), "--no-progress",
                      "--out", str(tmp_path / "ev")]) == 0
    got = json.loads((tmp_path / "ev" / "eval.json").read_text())
    assert got["algo"] == "ppo" and got["trained_episodes"] == 300
    assert got["scenario_hash"] == committed["scenario_hash"]
    assert abs(got["mean_return"] - committed["mean_return"]) <= committed["mean_return_ci95"]


def test_uavris_eval_reads_the_ppo_zip_file_itself(tmp_path):
    """Naming the committed ppo.zip instead of its folder evaluates the same run (it was
    read as a torch checkpoint and refused)."""
    from uavris_agent.cli import eval_main

    run = ROOT / "checkpoints" / "paper-default" / "ppo-seed0"
    for name, path in (("dir", run), ("zip", run / "ppo.zip")):
        assert eval_main(["--checkpoint", str(path), "--episodes", "1", "--seed", "7",
                          "--num-envs", "2", "--no-progress", "--out",
                          str(tmp_path / name)]) == 0
    by_dir, by_zip = (json.loads((tmp_path / n / "eval.json").read_text())
                      for n in ("dir", "zip"))
    assert by_zip["mean_return"] == by_dir["mean_return"]
    assert by_zip["checkpoint"] == by_dir["checkpoint"] == str(run)


def test_uavris_eval_refuses_a_ppo_zip_without_its_environment(tmp_path, capsys):
    import shutil

    from uavris_agent.cli import eval_main

    shutil.copyfile(ROOT / "checkpoints" / "paper-default" / "ppo-seed0" / "ppo.zip",
                    tmp_path / "ppo.zip")
    assert eval_main(["--checkpoint", str(tmp_path), "--episodes", "1", "--seed", "1"]) == 2
    assert "no readable config.json" in capsys.readouterr().err


@pytest.mark.slow  # plays 3 x 64 episodes in the paper's 29-branch action space
@pytest.mark.parametrize("label", ["ppo-batched-seed6000", "ppo-batched-seed8000",
                                   "ppo-batched-seed10000"])
def test_ppo_batched_beats_every_state_blind_policy_and_uses_the_state(label):
    """The claim of results.md and README: on paper-default, in the paper's own action
    space, each committed ``ppo-batched`` seed beats the best constant action and the
    best heuristic by more than the paired 95 % interval on the held-out seed, and loses
    return when it is fed another row's observation. Replayed here from the committed
    checkpoint, not read from the table."""
    from uavris_agent.actors import ConstantActor, load_learner
    from uavris_agent.episodes import play, shuffle_rows
    from uavris_agent.protocol import _heuristics, paired

    result = json.loads((ROOT / "learning" / "paper-default" / "protocol.json").read_text())
    s = result["settings"]
    ev = (s["eval_seed"], s["eval_rounds"], s["num_envs"])
    env, actor, algo = load_learner(ROOT / "checkpoints" / "paper-default" / label,
                                    s["num_envs"])
    assert algo == "ppo-batched"
    entry = {e["environment_hash"]: e for e in result["environments"]}[env.stable_hash()]
    assert entry["environment"].startswith("RIS controlled, moves compass, power delta")
    got = play(env, actor, *ev)[0]
    blind = play(env, ConstantActor(entry["best_constant"]["action"], s["num_envs"]), *ev)[0]
    weakest = play(env, _heuristics(env, entry["best_constant"]["action"],
                                    s["num_envs"])["weakest"], *ev)[0]
    shuffled = play(env, actor, *ev, transform=shuffle_rows(s["shuffle_seed"]))[0]
    for name, other in (("best constant", blind), ("weakest", weakest),
                        ("its shuffled self", shuffled)):
        mean, half = paired(got.returns, other.returns)
        assert mean - half > 0, (label, name, mean, half)
    row = entry["rows"][label]
    assert abs(got.returns.mean() - row["mean_return"]) <= row["mean_return_ci95"]


def test_the_committed_headline_claims_are_computed_from_the_committed_claims_figure():
    """docs/results/headline.json and headline.md (the claims table of results.md) are
    what uavris_agent.headline gives for the committed claims.csv and claims-episodes.csv,
    and results.md quotes that table."""
    from uavris_agent.headline import answer, markdown

    got = answer(ROOT)
    committed = json.loads((ROOT / "headline.json").read_text())
    assert [r["verdict"] for r in got["claims"]] == [r["verdict"] for r in committed["claims"]]
    assert json.loads(json.dumps(got["claims"], default=float)) == committed["claims"]
    table = markdown(got)
    assert (ROOT / "headline.md").read_text().strip() == table
    assert table in (ROOT.parent / "results.md").read_text()


def test_the_paper_budget_tables_are_computed_from_its_committed_figure():
    """results.md's budget comparison and its paper-budget claims table are what
    figure_tables.budget_markdown and headline give for the committed files."""
    from uavris_agent.figure_tables import budget_markdown
    from uavris_agent.headline import answer, markdown

    paper = ROOT / "paper-budget"
    summary = json.loads((paper / "claims.json").read_text())
    assert summary["budget"] == "paper" and summary["seeds"] >= 1
    table = budget_markdown(json.loads((ROOT / "claims.json").read_text()), summary)
    results = (ROOT.parent / "results.md").read_text()
    assert table in results
    got = answer(paper)
    assert json.loads(json.dumps(got["claims"], default=float)) == \
        json.loads((paper / "headline.json").read_text())["claims"]
    assert (paper / "headline.md").read_text().strip() == markdown(got)
    assert markdown(got) in results
