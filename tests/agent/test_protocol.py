"""The comparison protocol (issue #22): episodes played on fixed streams, the best
constant action, paired differences, the state ablation, and the seed rule.

The physics is not what is tested here; what is tested is that the protocol tells a
policy that uses its observation from one that does not: a hand-written rule that flies
toward the users (read from the observation) against every constant compass move, and
a constant wrapped as a "learner"."""

from __future__ import annotations

import numpy as np
import pytest
from uavris_agent import compare as compare_mod
from uavris_agent.actors import ConstantActor, PlannerActor, PolicyActor, spec_of
from uavris_agent.episodes import check_disjoint_streams, play, replace_columns, shuffle_rows
from uavris_agent.protocol import (
    BLIND,
    PLANNER,
    ProtocolSettings,
    _heuristics,
    judge_actors,
    observation_groups,
    protocol_markdown,
    search_constant,
)
from uavris_common.algorithms import algo_scenario_overrides
from uavris_common.config import load_scenario
from uavris_sim.layout import ObservationLayout

# small with a large area and the move as the only branch: where the UAV flies matters
# (a constant compass move ends in a corner or hovers far from the users)
OPEN = {"ris.mode": "aligned", "access.power_allocation": "fixed", "area.x_max_m": 800.0,
        "area.y_max_m": 800.0, "episode.length_slots": 40}


@pytest.fixture(scope="module")
def env():
    return load_scenario("small", OPEN)


class TowardUsers:
    """Fly the compass move that closes most of the way to the users' centroid, as read
    from the observation (normalised positions); hover when there."""

    def __init__(self, scenario):
        self.sl = ObservationLayout.for_scenario(scenario).slices()

    def act(self, obs, explore=False):
        uav = obs[:, self.sl["uav_xy"]]
        users = obs[:, self.sl["user_xy"]].reshape(len(obs), -1, 2).mean(axis=1)
        d = users - uav
        along_x = np.abs(d[:, 0]) >= np.abs(d[:, 1])
        move = np.where(along_x, np.where(d[:, 0] > 0, 1, 0), np.where(d[:, 1] > 0, 4, 3))
        return np.where(np.abs(d).max(axis=1) < 0.02, 2, move)[:, None].astype(np.int64)


class Hover:
    """A constant wrapped as if it were a learner."""

    def act(self, obs, explore=False):
        return np.full((len(obs), 1), 2, dtype=np.int64)


SETTINGS = ProtocolSettings(eval_rounds=2, selection_rounds=1, planner_horizon=2,
                            planner_samples=2)


@pytest.fixture(scope="module")
def judged(env):
    return judge_actors(env, {"rule": PolicyActor(TowardUsers(env)), "hover": PolicyActor(Hover())},
                        SETTINGS)


def test_play_gives_the_episodes_uavris_eval_plays():
    """The per-round means of ``play`` are the metrics rows of the trainer's lockstep loop
    (SimRun + AgentRun) for the same policy and seed."""
    rows = compare_mod._rollout_eval(None, "small", "static", 3, 777, 5, {})["metrics"]
    sc = load_scenario("small")
    noop = spec_of(sc, 5)["noop_action"]
    got = play(sc, ConstantActor(noop, 5), 777, 3, 5)[0]
    assert got.returns.reshape(3, 5).mean(axis=1) == pytest.approx([r["reward"] for r in rows],
                                                                   rel=1e-12)
    assert got.energy_j.reshape(3, 5).mean(axis=1) == pytest.approx(
        [r["energy_j"] for r in rows], rel=1e-12)


def test_blocks_of_a_batch_are_the_runs_they_would_be_alone(env):
    actions = np.array([[0], [2], [4]])
    together = play(env, ConstantActor(actions, 4), 31, 2, 4, copies=3)
    for a, res in zip(actions, together):
        alone = play(env, ConstantActor(a, 4), 31, 2, 4)[0]
        np.testing.assert_array_equal(res.returns, alone.returns)
        np.testing.assert_array_equal(res.satisfied, alone.satisfied)


def test_overlapping_streams_are_named():
    with pytest.raises(ValueError, match=r"training seed 0 \(0\) and training seed 1 \(1\) "
                                         r"share 15 of their 16"):
        compare_mod.check_training_seeds([0, 1, 2], 16, 12345, 20000)
    with pytest.raises(ValueError, match="evaluation seed"):
        compare_mod.check_training_seeds([12340], 16, 12345, 20000)
    with pytest.raises(ValueError, match="distinct"):
        compare_mod.check_training_seeds([5, 5], 16, 12345, 20000)
    compare_mod.check_training_seeds(compare_mod.DEFAULT_SEEDS, 16, 12345, 20000)
    compare_mod.check_training_seeds(compare_mod.DEFAULT_SEEDS, 1000, 12345, 20000)
    check_disjoint_streams({"a": 0, "b": 16}, 16)  # adjacent, not shared
    assert compare_mod.shared_streams([0, 1, 2], 16) == [
        "training seeds 0 and 1 share 15 of 16 streams",
        "training seeds 0 and 2 share 14 of 16 streams",
        "training seeds 1 and 2 share 15 of 16 streams"]


def test_compare_refuses_overlapping_training_seeds_before_training(tmp_path, capsys):
    rc = compare_mod.main(["--scenario", "small", "--algos", "ddqn-tuned", "--seeds", "0,1",
                           "--rounds", "1", "--out", str(tmp_path / "out"), "--no-progress"])
    assert rc != 0
    assert "share 15 of their 16 environment streams" in capsys.readouterr().err
    assert not (tmp_path / "out" / "runs").exists()


def test_a_rule_that_reads_the_state_beats_the_best_constant_and_uses_it(judged):
    rule = judged["rows"]["rule"]
    best = judged["best_constant"]
    assert best["searched"].startswith("every one of the 5")
    assert rule["beats_best_constant"], rule["vs_best_constant"]
    assert rule["uses_state"], rule["shuffle_drop"]
    # it reads the positions: replacing them by their mean costs return
    assert rule["group_drops"]["uav_xy"]["mean"] > 0
    assert rule["group_drops"]["user_xy"]["mean"] > 0
    md = protocol_markdown({"scenario": "small", "settings": judged["settings"],
                            "environments": [judged]})
    assert "| rule |" in md and "uses the state" in md and "| yes |" in md


def test_a_constant_dressed_as_a_learner_does_not_use_the_state(judged):
    hover = judged["rows"]["hover"]
    assert hover["uses_state"] is False
    assert hover["shuffle_drop"]["mean"] == 0.0 and hover["shuffle_drop"]["ci95"] == 0.0
    for g, d in hover["group_drops"].items():
        assert d["mean"] == 0.0, g
    # hovering is one of the constants searched: it cannot beat the best of them on the
    # selection seed, and does not here on the evaluation seed by more than the interval
    assert not hover["beats_best_constant"]


def test_references_are_paired_against_the_best_constant(judged):
    rows = judged["rows"]
    assert rows[BLIND]["vs_best_constant"]["mean"] == 0.0
    for name in ("weakest", "greedy", PLANNER):
        assert rows[name]["episodes"] == rows[BLIND]["episodes"] == 32
    assert set(rows[PLANNER]["planner_minus"]) == {BLIND, "weakest", "greedy"}


def test_coordinate_ascent_over_one_branch_is_the_grid(env):
    grid = search_constant(env, SETTINGS)
    coord = search_constant(env, ProtocolSettings(selection_rounds=1, max_grid=2))
    assert coord["searched"].startswith("coordinate ascent")
    assert coord["action"] == grid["action"]


def test_observation_groups_cover_every_column_once():
    for name, ov in (("paper-default", {}), ("ris-compact", None)):
        base = load_scenario(name)
        sc = load_scenario(name, ov if ov is not None else
                           algo_scenario_overrides("ddqn-tuned", {}, base=base))
        cols = np.concatenate(list(observation_groups(sc).values()))
        assert sorted(cols.tolist()) == list(range(ObservationLayout.for_scenario(sc).dim))
    tuned = load_scenario("paper-default", algo_scenario_overrides("ddqn-tuned", {}))
    assert "feedback" in observation_groups(tuned)


def test_transforms():
    obs = np.arange(12, dtype=np.float32).reshape(4, 3)
    shuffled = shuffle_rows(0)(obs)
    assert sorted(map(tuple, shuffled)) == sorted(map(tuple, obs))
    assert not np.any(np.all(shuffled == obs, axis=1))  # no row sees its own
    out = replace_columns([0, 2], np.array([9.0, 8.0]))(obs)
    assert np.all(out[:, 0] == 9.0) and np.all(out[:, 2] == 8.0)
    np.testing.assert_array_equal(out[:, 1], obs[:, 1])
    with pytest.raises(ValueError, match="2 rows"):
        shuffle_rows(0)(obs[:1])


def test_the_planner_reads_the_simulator_without_changing_it(env):
    """A planner whose actions are thrown away leaves the episodes those of the constant:
    its look-ahead runs on copies of the worlds and on streams of its own."""
    spec = spec_of(env, 4)
    planner = PlannerActor([2], spec["action_branch_names"], spec["action_nvec"], 3, 2)
    hover = ConstantActor([2], 4)

    def shadow(obs, info, sim, t):
        planner(obs, info, sim, t)
        return hover(obs, info, sim, t)

    a = play(env, shadow, 5, 1, 4)[0]
    b = play(env, hover, 5, 1, 4)[0]
    np.testing.assert_array_equal(a.returns, b.returns)


def test_heuristics_get_the_best_constant_split():
    base = load_scenario("small")
    env = load_scenario("small", algo_scenario_overrides("ddqn-tuned", {}, base=base))
    spec = spec_of(env, 3)
    assert spec["action_branch_names"] == ["move_to_user", "split_0"]
    heur = _heuristics(env, [1, 3], 3)
    assert heur["weakest"].fixed == {1: 3} and heur["greedy"].fixed == {1: 3}
    res = play(env, heur["weakest"], 3, 1, 3)[0]
    assert res.first_branch_counts[0] == 0  # the weakest heuristic never hovers


def test_protocol_settings_are_checked():
    with pytest.raises(ValueError, match="share"):
        ProtocolSettings(selection_seed=12340).check()
    with pytest.raises(ValueError, match="num_envs"):
        ProtocolSettings(num_envs=1).check()
    with pytest.raises(ValueError, match="planner_samples"):
        ProtocolSettings(planner_samples=0).check()
