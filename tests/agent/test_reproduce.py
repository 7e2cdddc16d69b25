"""`uavris reproduce`: each figure's quick budget on a reduced grid.

Checks the files exist and parse, hold one row per (point, seed) (per episode
for the convergence curves, per slot for the rate-over-time traces), and that
the JSON aggregates equal those recomputed here from the CSV.
"""

import csv
import json
import math

import numpy as np
import pytest
from uavris_agent.figures import FIGURES, points_for
from uavris_agent.reproduce import main, reproduce
from uavris_agent.stats import ci95_half_width

ENERGY_FIGURES = ("energy-vs-power", "energy-vs-elements", "ablation", "altitude",
                  "energy-models", "claims")


def test_ci95_known_values():
    # t_{0.975,1} = 12.706; values 1, 3: mean 2, s = sqrt(2), half-width 12.706*sqrt(2)/sqrt(2)
    assert ci95_half_width([1.0, 3.0]) == pytest.approx(12.706)
    # t_{0.975,4} = 2.776; values 1..5: s = sqrt(2.5)
    assert ci95_half_width([1, 2, 3, 4, 5]) == pytest.approx(2.776 * math.sqrt(2.5) / math.sqrt(5))
    assert ci95_half_width([4.0]) is None


def test_welch_interval_known_values():
    from uavris_agent.stats import welch_ci

    # means 2 and 7; s_a^2/n_a = 1/3, s_b^2/n_b = (20/3)/4 = 5/3, se^2 = 2;
    # Welch-Satterthwaite df = 4 / ((1/3)^2/2 + (5/3)^2/3) = 4.08 -> t_{0.975,4} = 2.776
    m, h = welch_ci([1, 2, 3], [4, 6, 8, 10])
    assert m == pytest.approx(-5.0)
    assert h == pytest.approx(2.776 * math.sqrt(2.0))
    assert welch_ci([1.0], [2.0, 3.0])[1] is None


@pytest.mark.parametrize("figure", ENERGY_FIGURES)
def test_every_energy_figure_has_greedy_and_static_at_every_x(figure):
    points = points_for(figure, "full", 1)
    for x in {p.x for p in points}:
        algos = {p.algo for p in points if p.x == x}
        assert {"greedy", "static"} <= algos, (figure, x, algos)


def test_bad_figure_and_budget_exit_2(capsys):
    assert main(["fig-12", "--out", "/tmp/x"]) == 2
    assert "unknown figure" in capsys.readouterr().err
    assert main(["ablation", "--budget", "huge", "--out", "/tmp/x"]) == 2
    assert main(["ablation", "--seeds", "11", "--out", "/tmp/x"]) == 2
    assert "--seeds must be 1 to 10" in capsys.readouterr().err


def _recompute(rows):
    groups = {}
    for r in rows:
        groups.setdefault((r["series"], r["x"], r["index"]), []).append(r)
    return groups


@pytest.mark.parametrize("figure", FIGURES)
def test_quick_reduced_grid(figure, tmp_path):
    seeds = 2
    summary = reproduce(figure, "quick", seeds, tmp_path, workers=1, progress=False,
                        grid_limit=2, train_episodes=2)
    for ext in ("csv", "json", "png"):
        assert (tmp_path / f"{figure}.{ext}").stat().st_size > 0
    assert (tmp_path / f"{figure}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with (tmp_path / f"{figure}.csv").open() as f:
        rows = list(csv.DictReader(f))
    points = summary["points"]
    assert points == 2 * seeds
    ids = {(r["series"], r["x"], r["seed"]) for r in rows}
    assert len(ids) == points  # every (point, seed) present
    if figure == "convergence":
        assert len(rows) == points * 2  # one row per training episode
    elif figure == "rate-over-time":
        assert len(rows) == points * 60  # one row per slot of the evaluation episode
    else:
        assert len(rows) == points  # one row per point and seed
    # aggregates recomputed from the CSV
    data = json.loads((tmp_path / f"{figure}.json").read_text())
    metric = "sum_rate_mbps" if figure == "rate-over-time" else "energy_j"
    groups = _recompute(rows)
    assert len(data["aggregates"]) == len(groups)
    for agg in data["aggregates"]:
        key = (agg["series"], "" if agg["x"] is None else str(agg["x"]),
               "" if agg["index"] is None else str(agg["index"]))
        members = groups[key]
        vals = [float(m[metric]) for m in members]
        assert agg[metric]["mean"] == pytest.approx(np.mean(vals))
        assert agg[metric]["ci95"] == pytest.approx(ci95_half_width(vals))
        assert agg["seeds"] == sorted(int(m["seed"]) for m in members)
    assert len(list((tmp_path / "configs" / figure).glob("*.json"))) == 2


def test_interrupted_reproduction_resumes_without_redoing(tmp_path):
    reproduce("ablation", "quick", 1, tmp_path, workers=1, progress=False, grid_limit=2,
              train_episodes=1)
    files = sorted((tmp_path / "points" / "ablation").glob("*.json"))
    assert len(files) == 2
    kept, removed = files
    kept_mtime = kept.stat().st_mtime_ns
    removed.unlink()  # as if the run had been interrupted before this point
    reproduce("ablation", "quick", 1, tmp_path, workers=1, progress=False, grid_limit=2,
              train_episodes=1)
    assert kept.stat().st_mtime_ns == kept_mtime  # not redone
    assert removed.is_file()  # redone


@pytest.mark.parametrize("figure", ENERGY_FIGURES + ("rate-over-time",))
def test_the_policies_of_a_configuration_share_its_environment(figure):
    """D-DQN, PPO-batched and the best constant act in one environment and action
    space (the comparison is like for like, and their evaluations are paired)."""
    from uavris_agent.figure_point import point_scenario

    points = points_for(figure, "full", 2)
    by_cell = {}
    for p in points:
        if p.policy in ("D-DQN", "PPO-batched", "best constant"):
            by_cell.setdefault((p.group, p.x), {}).setdefault(
                p.policy, set()).add(point_scenario(p).stable_hash())
    assert by_cell
    for cell, envs in by_cell.items():
        assert set(envs) == {"D-DQN", "PPO-batched", "best constant"}, cell
        assert len(set().union(*envs.values())) == 1, (figure, cell, envs)
    # the best constant and the references are played once, the learners per seed
    assert {p.seed for p in points if not p.trains} == {0}
    assert {p.seed for p in points if p.trains} == {0, 10_000}


@pytest.mark.parametrize("figure", FIGURES)
def test_no_two_runs_share_an_environment_stream(figure):
    from uavris_agent.episodes import check_disjoint_streams
    from uavris_agent.figures import EVAL_SEED, MAX_SEEDS, SELECTION_SEED

    points = points_for(figure, "full", MAX_SEEDS)
    widest = max(max(p.num_envs, p.eval_num_envs) for p in points)
    seeds = {f"training seed {s}": s for s in sorted({p.seed for p in points if p.trains})}
    check_disjoint_streams(seeds | {"evaluation": EVAL_SEED, "selection": SELECTION_SEED},
                           widest)


def test_one_training_serves_every_figure_with_the_same_environment():
    """Fig. 7's D-DQN with the RIS and Fig. 8's at 20 dBm (paper-default's own power,
    spelled as an override there) are one run."""
    from uavris_agent.figure_point import point_scenario, train_id

    fig7 = next(p for p in points_for("rate-over-time", "full", 1)
                if p.series == "RIS | D-DQN")
    fig8 = next(p for p in points_for("energy-vs-power", "full", 1)
                if p.series == "RIS-NOMA | D-DQN" and p.x == 20.0)
    assert fig8.overrides and not fig7.overrides
    assert train_id(fig7, point_scenario(fig7)) == train_id(fig8, point_scenario(fig8))
    at10 = next(p for p in points_for("energy-vs-power", "full", 1)
                if p.series == "RIS-NOMA | D-DQN" and p.x == 10.0)
    assert train_id(at10, point_scenario(at10)) != train_id(fig8, point_scenario(fig8))


def test_paired_differences_are_recomputed_from_the_episodes(tmp_path):
    """The JSON's differences to the best constant equal a t-interval of the per-episode
    differences read back from FIGURE-episodes.csv (t_{0.975,7} = 2.365 for 8 episodes)."""
    summary = reproduce("ablation", "quick", 1, tmp_path, workers=1, progress=False,
                        grid_limit=5, train_episodes=2)
    with (tmp_path / "ablation-episodes.csv").open() as f:
        eps = list(csv.DictReader(f))
    by = {}
    for e in eps:
        by.setdefault(e["series"], []).append(e)
    assert {len(v) for v in by.values()} == {3 * 8}  # 3 rounds x 8 rows, one eval seed
    assert {e["eval_seed"] for e in eps} == {"1000000"}
    blind = {int(e["episode"]): e for e in by["designed phases | best constant"]}
    rows = {r["series"]: r for r in summary["vs_best_constant"]}
    assert set(rows) == {"designed phases | D-DQN", "designed phases | PPO-batched", "static"}
    for series, row in rows.items():
        d = np.array([float(e["energy_j"]) - float(blind[int(e["episode"])]["energy_j"])
                      for e in by[series]])
        assert row["energy_j"]["mean"] == pytest.approx(d.mean())
        if d.std() > 0:
            t = 2.069  # t_{0.975,23}
            assert row["energy_j"]["ci95"] == pytest.approx(t * d.std(ddof=1) / math.sqrt(24))
    # the energy figure shows the satisfied fraction next to the energy, and the best
    # constant it was paired with is recorded
    assert "designed phases | best constant" in summary["best_constants"]
    assert all("satisfied_fraction" in a for a in summary["aggregates"])
    from uavris_agent.figure_tables import figure_markdown

    table = figure_markdown(summary)
    d = rows["designed phases | D-DQN"]["return"]
    assert f"{d['mean']:+.1f} ± {d['ci95']:.1f}" in table
    assert table.splitlines()[0].startswith("| configuration | x | D-DQN | PPO-batched |")


def test_an_interrupted_training_continues_from_its_checkpoint(tmp_path):
    """A point whose training was cut off resumes from the run's last checkpoint: its
    curve's first rounds are the ones the cut-off sitting trained."""
    import uavris_agent.figure_point as rep
    from uavris_agent.train import train

    point = next(p for p in points_for("convergence", "quick", 1) if p.algo == "ddqn")
    from dataclasses import replace

    point = replace(point, train_episodes=4)
    env = rep.point_scenario(point)
    run_dir = tmp_path / "work" / rep.train_id(point, env)
    partial = train(point.scenario, point.algo, 2, point.seed, run_dir,
                    num_envs=point.num_envs, force=True, progress=False, checkpoint_every=1)
    result = rep.run_point(point, str(tmp_path))
    assert [c["episode"] for c in result["train_curve"]] == [0, 1, 2, 3]
    assert [c["reward"] for c in result["train_curve"][:2]] == \
        [row["reward"] for row in partial.metrics]
    fresh = rep.run_point(replace(point, seed=10_000), str(tmp_path))
    assert len(fresh["train_curve"]) == 4


def test_training_flatness_tells_a_flat_curve_from_a_moving_one():
    from uavris_agent.figures import Point
    from uavris_agent.figure_data import training_flatness

    rng = np.random.default_rng(0)
    flat = [{"reward": float(v)} for v in -200 + rng.normal(0, 1, 100)]
    ramp = [{"reward": float(v)} for v in -200 + np.arange(100) + rng.normal(0, 1, 100)]
    pts = [Point("f", "flat", None, "ddqn", "small", seed=0),
           Point("f", "ramp", None, "ddqn", "small", seed=1)]
    out = training_flatness(pts, {pts[0].point_id: {"train_curve": flat},
                                  pts[1].point_id: {"train_curve": ramp}})
    assert [o["flat"] for o in out] == [True, False]
    assert out[1]["last_minus_previous"]["mean"] == pytest.approx(20.0, abs=1.0)


def test_long_curves_are_summarised_as_block_means():
    from uavris_agent.figure_data import window_curves

    rows = [{"series": "D-DQN", "x": None, "seed": 0, "index": i, "energy_j": float(i),
             "satisfied_fraction": 0.5, "sum_rate_mbps": None, "reward": -float(i)}
            for i in range(250)]
    out = window_curves(rows, windows=100)
    assert len(out) == 84  # blocks of ceil(250 / 100) = 3 rounds
    assert out[0]["index"] == 2 and out[0]["energy_j"] == pytest.approx(1.0)
    assert out[-1]["index"] == 249 and out[-1]["energy_j"] == pytest.approx(249.0)
    assert out[0]["sum_rate_mbps"] is None


def test_the_paper_budget_reuses_the_full_budgets_references():
    """In one output folder the paper budget adds only its longer trainings: the best
    constants, static and greedy are the full budget's points."""
    full = {p.point_id for p in points_for("claims", "full", 1) if not p.trains}
    paper = [p for p in points_for("claims", "paper", 1)]
    assert {p.point_id for p in paper if not p.trains} == full
    assert {p.train_episodes for p in paper if p.algo == "ddqn"} == {2000}
    assert {p.train_episodes for p in paper if p.algo == "ppo-batched"} == {200}
    assert len({p.x for p in points_for("altitude", "paper", 1)}) == 5  # the long grid


def test_a_learners_seeds_are_summarised_over_the_seeds_in_the_tables():
    from uavris_agent.figure_tables import figure_markdown

    agg = lambda series, policy: {"series": series, "x": None, "index": None,  # noqa: E731
                                  "group": "g", "policy": policy,
                                  "energy_j": {"mean": 9000.0, "ci95": None},
                                  "satisfied_fraction": {"mean": 0.5, "ci95": None}}
    paired = [{"series": "g | PPO-batched", "x": None, "seed": s,
               "return": {"mean": m, "ci95": 1.0}} for s, m in ((0, 10.0), (10_000, 14.0))]
    summary = {"aggregates": [agg("g | PPO-batched", "PPO-batched"),
                              agg("g | best constant", "best constant")],
               "vs_best_constant": paired}
    table = figure_markdown(summary)
    # mean 12, t_{0.975,1} = 12.706 x s (2.83) / sqrt(2) = 25.4
    assert "+12.0 ± 25.4" in table and "over the seeds" in table
