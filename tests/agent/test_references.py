"""The weakest-user heuristic, the oracle and causal ceilings, and `uavris compare`."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from uavris_agent.ceilings import CeilingPolicy, evaluate_ceiling, full_budget_splits
from uavris_agent.compare import main as compare_main
from uavris_agent.greedy import WeakestUserPolicy
from uavris_agent.learner import AgentRun
from uavris_common.config import load_scenario
from uavris_sim.runner import SimRun

NAMES = ["move", "power_0", "power_1"]
NOOP = [2, 1, 1]
NVEC = [5, 3, 3]


def _info(uav_xy, users_xy, rates):
    b = len(uav_xy)
    return {"uav_position_m": np.c_[np.asarray(uav_xy, float), np.full(b, 100.0)],
            "user_positions_m": np.asarray(users_xy, float),
            "rates_bps": np.asarray(rates, float), "rate_min_bps": np.full(b, 1e6)}


def test_weakest_flies_toward_the_user_with_the_least_margin_even_when_all_are_satisfied():
    pol = WeakestUserPolicy(NAMES, NOOP, NVEC)
    info = _info([[0, 0], [0, 0], [50, 50]],
                 [[[10, 0], [0, -30]], [[-40, 5], [0, 20]], [[50, 90], [50, 60]]],
                 [[5e6, 2e6], [1.5e6, 3e6], [4e6, 3e6]])
    a = pol.act(np.zeros((3, 4)), info=info)
    # row 0: user 1 (margin 2) lies at -y; row 1: user 0 at -x; row 2: user 1 at +y
    assert a[:, 0].tolist() == [3, 0, 4]
    assert (a[:, 1:] == 1).all()  # powers untouched


def test_full_budget_splits_are_every_composition():
    s = full_budget_splits(16, 4)
    assert s.shape == (math.comb(19, 3), 4) == (969, 4)
    assert (s.sum(axis=1) == 16).all() and (s >= 0).all()
    assert len({tuple(r) for r in s}) == len(s)
    assert full_budget_splits(3, 1).tolist() == [[3]]


SMALL_ALIGNED = {"ris.mode": "aligned"}


def test_the_oracle_gets_exactly_the_reward_it_expects_and_never_less_than_weakest():
    """The oracle scores every split on copies of the worlds that draw this slot's random
    numbers; the real step must then give exactly the expected reward. Its moves are the
    weakest-user moves, and the initial split is one of its candidates, so its reward in
    every slot is at least the heuristic's in the same slot from the same state."""
    sc = load_scenario("small", SMALL_ALIGNED)
    sim = SimRun(sc, 3, 7, 1)
    agent = AgentRun(sim.spec(), "weakest", {}, 0, learn=False, explore=False)
    policy = CeilingPolicy("oracle", sim, sim.spec())
    agent.policy = policy
    rec = sim.start()
    checked = 0
    while rec is not None:
        actions = agent.on_record(rec)
        if actions is None:
            break
        expected = policy.last_expected_reward.copy()
        rec = sim.advance(actions)
        np.testing.assert_allclose(rec.rewards, expected, rtol=0, atol=1e-12)
        checked += 1
    assert checked == sc.episode.length_slots

    # the first slot: same state, same move (the last slot's rates are the same), and
    # the initial split among the candidates, so the oracle's reward is at least as high
    first = []
    for kind in ("oracle", "weakest"):  # paper-default: some users fail at the start
        run = SimRun(load_scenario("paper-default", SMALL_ALIGNED), 4, 7, 1)
        ag = AgentRun(run.spec(), "weakest", {}, 0, learn=False, explore=False)
        if kind == "oracle":
            ag.policy = CeilingPolicy("oracle", run, run.spec())
        first.append(run.advance(ag.on_record(run.start())))
    np.testing.assert_array_equal(first[0].info["energy_j"], first[1].info["energy_j"])
    assert (first[0].rewards >= first[1].rewards).all()
    assert (first[0].rewards > first[1].rewards).any()  # and it does use its knowledge


def test_causal_ceiling_is_deterministic_and_refuses_a_non_aligned_ris():
    a = evaluate_ceiling("causal", "small", 1, 3, num_envs=2, samples=2)
    b = evaluate_ceiling("causal", "small", 1, 3, num_envs=2, samples=2)
    assert [r["reward"] for r in a] == [r["reward"] for r in b]
    sim = SimRun(load_scenario("small"), 1, 0, 1)
    with pytest.raises(ValueError, match="aligned"):
        CeilingPolicy("causal", sim, sim.spec())


@pytest.mark.slow  # the whole compare CLI, three times, with the protocol
def test_compare_trains_resumes_and_writes_the_table(tmp_path, capsys):
    out = tmp_path / "cmp"
    base = ["--scenario", "small", "--seeds", "0", "--eval-rounds", "2", "--num-envs", "2",
            "--out", str(out), "--no-progress", "--no-plots", "--ceiling-samples", "1"]
    assert compare_main(base + ["--algos", "ddqn-tuned,static,weakest,causal", "--rounds", "2"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["policies"]) == {"ddqn-tuned", "static", "weakest", "causal"}
    # the comparison protocol ran on the learner, in its own action space
    protocol = json.loads((out / "protocol.json").read_text())
    (env,) = protocol["environments"]
    assert env["action_branch_names"][0] == "move_to_user"
    assert {"best constant", "weakest", "greedy", "planner", "ddqn-tuned-seed0"} <= set(env["rows"])
    assert "uses the state" in (out / "table.md").read_text()
    assert "| ddqn-tuned-seed0 |" in capsys.readouterr().out
    assert summary["policies"]["causal"]["gap_closed_static_to_causal"] == pytest.approx(1.0)
    # the summary rebuilt from the evaluations alone is the same (nothing re-run)
    (out / "summary.json").unlink()
    assert compare_main(base + ["--algos", "ddqn-tuned,static,weakest,causal,oracle",
                                "--rounds", "2", "--summarise-only"]) == 0
    assert "oracle: no evaluation" in capsys.readouterr().err
    assert json.loads((out / "summary.json").read_text()) == summary
    slim = out / "checkpoints" / "ddqn-tuned-seed0" / "checkpoint.pt"
    full = out / "runs" / "ddqn-tuned-seed0" / "checkpoint.pt"
    assert slim.stat().st_size < full.stat().st_size
    ev = json.loads((out / "eval" / "ddqn-tuned-seed0" / "eval.json").read_text())
    for key in ("mean_return", "mean_energy_j", "satisfied_fraction"):
        assert math.isfinite(ev[key])
    # a second call continues the run to the new budget instead of starting over
    assert compare_main(base + ["--algos", "ddqn-tuned", "--rounds", "3"]) == 0
    cfg = json.loads((out / "runs" / "ddqn-tuned-seed0" / "config.json").read_text())
    assert cfg["resumed_at_episodes"] == [2]
    rows = (out / "runs" / "ddqn-tuned-seed0" / "metrics.csv").read_text().splitlines()
    assert len(rows) == 1 + 3
    # the slim copy evaluates with `uavris eval`
    from uavris_agent.cli import eval_main

    assert eval_main(["--checkpoint", str(slim.parent), "--episodes", "1", "--seed", "99",
                      "--no-progress", "--out", str(tmp_path / "ev")]) == 0
    assert json.loads((tmp_path / "ev" / "eval.json").read_text())["trained_episodes"] == 3
    # a fresh clone holds only the slim copies: the run continues from its copy
    import shutil

    shutil.rmtree(out / "runs")
    assert compare_main(base + ["--algos", "ddqn-tuned", "--rounds", "4"]) == 0
    cfg = json.loads((out / "runs" / "ddqn-tuned-seed0" / "config.json").read_text())
    assert cfg["resumed_at_episodes"] == [2, 3]
    rows = (out / "runs" / "ddqn-tuned-seed0" / "metrics.csv").read_text().splitlines()
    assert len(rows) == 1 + 4


@pytest.mark.parametrize("args, match", [
    (["--algos", "nope"], "unknown algo"),
    (["--eval-seed", "0"], "held out"),
    (["--rounds", "0"], ">= 1"),
    (["--set", "novalue"], "KEY=VALUE"),
])
def test_compare_bad_input_exits_2(tmp_path, capsys, args, match):
    code = compare_main(["--scenario", "small", "--out", str(tmp_path / "x"), "--seeds", "0",
                         *args])
    assert code == 2
    assert match in capsys.readouterr().err


def test_tuned_agent_settings_fit_the_scenario():
    """ddqn-tuned runs with the aligned RIS, the feedback observation and the absolute NOMA
    power split; on an OMA scenario the split (NOMA only) is left out, and a user's own
    setting of a key always wins."""
    from uavris_common.algorithms import algo_scenario_overrides

    noma = algo_scenario_overrides("ddqn-tuned", base=load_scenario("paper-default"))
    assert noma == {"ris.mode": "aligned", "observation.feedback": True,
                    "access.power_action": "split", "uav.move_action": "toward_user"}
    oma = algo_scenario_overrides("ddqn-tuned", base=load_scenario("paper-oma"))
    assert "access.power_action" not in oma and oma["ris.mode"] == "aligned"
    mine = algo_scenario_overrides("ddqn-tuned", {"ris__mode": "random"},
                                   base=load_scenario("paper-default"))
    assert "ris.mode" not in mine
    assert algo_scenario_overrides("static") == {}
    with pytest.raises(ValueError, match="unknown algo"):
        algo_scenario_overrides("nope")
