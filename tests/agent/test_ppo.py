"""Batched PPO (``ppo-batched``, issue #24): GAE against hand-computed numbers, the
rollout's cut at an episode's end, preallocated storage, the device switch, seeded
reproducibility, resume == an unbroken run, the wall-clock budget, and a learning check
on `small` against random and the best constant action in its own action space."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from uavris_agent.cli import train_main
from uavris_agent.configs import PPOConfig
from uavris_agent.devices import resolve_device
from uavris_agent.ppo import PPOAgent, gae
from uavris_agent.train import TrainError, read_metrics, train

torch.set_num_threads(1)


def _t(rows) -> torch.Tensor:
    return torch.tensor(rows, dtype=torch.float32)


# -- GAE ---------------------------------------------------------------------------------


def test_gae_matches_a_hand_computed_trajectory():
    """T = 3 slots, two worlds; gamma 0.9, lambda 0.8 (gamma lambda = 0.72).

    World 0 runs on: delta = (1 + .9 * 1.0 - .5, 2 + .9 * 1.5 - 1.0, 3 + .9 * 2.0 - 1.5)
    = (1.4, 2.35, 3.3); A_2 = 3.3, A_1 = 2.35 + .72 * 3.3 = 4.726,
    A_0 = 1.4 + .72 * 4.726 = 4.80272.
    World 1 ends terminally after slot 1 (continues = 1, 0, 1): delta_1 = 2 - 1.0 = 1.0,
    A_1 = 1.0, A_0 = 1.4 + .72 * 1.0 = 2.12; A_2 = 3.3 as in world 0."""
    rewards = _t([[1, 1], [2, 2], [3, 3]])
    values = _t([[0.5, 0.5], [1.0, 1.0], [1.5, 1.5]])
    next_value = _t([2.0, 2.0])
    continues = _t([[1, 1], [1, 0], [1, 1]])
    adv, ret = gae(rewards, values, next_value, continues, 0.9, 0.8)
    want = _t([[4.80272, 2.12], [4.726, 1.0], [3.3, 3.3]])
    torch.testing.assert_close(adv, want)
    torch.testing.assert_close(ret, want + values)


def test_gae_limits_lambda_one_and_zero():
    """lambda = 1: A_t + V_t is the discounted return bootstrapped from V(s_T);
    lambda = 0: A_t is the one-step TD error (Schulman et al. 2016, eqs. (17), (18))."""
    gen = torch.Generator().manual_seed(3)
    r = torch.randn(6, 4, generator=gen)
    v = torch.randn(6, 4, generator=gen)
    nv = torch.randn(4, generator=gen)
    ones = torch.ones(6, 4)
    g = 0.9
    _, ret = gae(r, v, nv, ones, g, 1.0)
    discounted = torch.stack([sum(g ** (k - t) * r[k] for k in range(t, 6)) + g ** (6 - t) * nv
                              for t in range(6)])
    torch.testing.assert_close(ret, discounted)
    adv0, _ = gae(r, v, nv, ones, g, 0.0)
    nxt = torch.cat([v[1:], nv[None]])
    torch.testing.assert_close(adv0, r + g * nxt - v)


# -- the rollout ------------------------------------------------------------------------


def _agent(**kw) -> PPOAgent:
    return PPOAgent(5, [3, 4], PPOConfig(**kw), device="cpu")


def test_episode_end_folds_the_bootstrap_into_the_last_slot_and_cuts():
    agent = _agent(rollout_steps=8, gamma=0.9, reward_scale=1.0)
    rng = np.random.default_rng(0)
    obs = rng.random((3, 5), dtype=np.float32)
    for _ in range(3):
        nxt = rng.random((3, 5), dtype=np.float32)
        a = agent.act(obs)
        agent.observe(obs, a, np.array([1.0, 2.0, 3.0]), nxt, np.zeros(3, bool))
        assert agent.update() is None  # 3 of 8 slots
        obs = nxt
    with torch.no_grad():
        boot = agent.net.value(torch.from_numpy(obs))
    agent.on_episode_end(1)
    buf = agent._rollout
    torch.testing.assert_close(buf["rewards"][2], _t([1.0, 2.0, 3.0]) + 0.9 * boot)
    torch.testing.assert_close(buf["continues"][:3], _t([[1] * 3, [1] * 3, [0] * 3]))


def test_a_terminal_slot_is_not_bootstrapped():
    agent = _agent(rollout_steps=8, gamma=0.9, reward_scale=1.0)
    obs = np.full((2, 5), 0.5, np.float32)
    agent.observe(obs, agent.act(obs), np.array([1.0, 1.0]), obs, np.array([True, False]))
    agent.on_episode_end(1)
    r = agent._rollout["rewards"][0]
    assert float(r[0]) == 1.0 and float(r[1]) != 1.0


def test_rollout_storage_is_allocated_once_and_update_empties_it():
    agent = _agent(rollout_steps=4, minibatches=2, epochs=2)
    obs = np.random.default_rng(1).random((6, 5), dtype=np.float32)
    ptrs, losses = None, []
    for _ in range(3):  # three rollouts
        for _ in range(4):
            agent.observe(obs, agent.act(obs), np.ones(6), obs, np.zeros(6, bool))
            losses.append(agent.update())
        now = {k: v.data_ptr() for k, v in agent._rollout.items()}
        assert ptrs is None or now == ptrs  # the same tensors, refilled
        ptrs = now
    assert [loss is None for loss in losses] == [True, True, True, False] * 3
    assert agent.rollouts == 3 and agent.grad_steps == 3 * 2 * 2
    with pytest.raises(RuntimeError, match="rollout is full"):
        for _ in range(5):
            agent.observe(obs, agent.act(obs), np.ones(6), obs, np.zeros(6, bool))


def test_bad_input_is_named():
    agent = _agent()
    with pytest.raises(ValueError, match=r"obs must have shape \(B, 5\)"):
        agent.act(np.zeros((2, 4), np.float32))
    obs = np.zeros((2, 5), np.float32)
    with pytest.raises(ValueError, match="nvec"):
        agent.observe(obs, np.array([[3, 0], [0, 0]]), np.ones(2), obs, np.zeros(2, bool))
    with pytest.raises(ValueError, match="rewards"):
        agent.observe(obs, np.zeros((2, 2), np.int64), np.array([1.0, np.nan]), obs,
                      np.zeros(2, bool))


def test_greedy_act_is_each_branch_mode():
    agent = _agent()
    obs = np.random.default_rng(2).random((7, 5), dtype=np.float32)
    want = agent.net.log_probs(torch.from_numpy(obs)).argmax(dim=-1).numpy()
    np.testing.assert_array_equal(agent.act(obs, explore=False), want)


# -- the device switch ------------------------------------------------------------------


def test_device_switch_on_cpu():
    assert resolve_device("cpu").type == "cpu"
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ValueError, match="'auto', 'cpu' or 'cuda"):
        resolve_device("tpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="no CUDA GPU"):
            resolve_device("cuda")
    # the initial weights are drawn on the CPU: the same whatever the device
    a, b = PPOAgent(5, [3, 4], PPOConfig(seed=4), "cpu"), PPOAgent(5, [3, 4], PPOConfig(seed=4),
                                                                 "auto")
    for p, q in zip(a.net.parameters(), b.net.parameters()):
        torch.testing.assert_close(p.cpu(), q.cpu())


def test_cli_refuses_an_unknown_device(tmp_path, capsys):
    rc = train_main(["--scenario", "small", "--algo", "ppo-batched", "--episodes", "1",
                     "--out", str(tmp_path / "r"), "--device", "tpu", "--no-progress"])
    assert rc != 0
    assert "device must be 'auto', 'cpu' or 'cuda" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


# -- runs -------------------------------------------------------------------------------

OPTS = {"rollout_steps": 12, "minibatches": 2, "epochs": 2}  # 12 does not divide 20 slots


def _rows(result):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in result.metrics]


def _same(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        for k in x:
            assert (np.isnan(x[k]) and np.isnan(y[k])) or x[k] == y[k], (x["episode"], k)


def test_seeded_runs_repeat_and_resume_equals_an_unbroken_run(tmp_path):
    kw = dict(num_envs=8, options=OPTS, progress=False, device="cpu")
    whole = train("small", "ppo-batched", 6, 3, tmp_path / "whole", checkpoint_every=3, **kw)
    again = train("small", "ppo-batched", 6, 3, tmp_path / "again", **kw)
    _same(_rows(whole), _rows(again))
    assert whole.config["device"] == "cpu"
    assert whole.config["scenario"]["uav"]["move_action"] == "toward_user"
    assert any(not np.isnan(r["loss"]) for r in whole.metrics), "no update happened"
    # 3 episodes x 20 slots = 60 = 5 rollouts of 12: stop at 4 episodes (80 slots) so the
    # checkpoint holds a partly filled rollout (80 = 6 x 12 + 8)
    train("small", "ppo-batched", 4, 3, tmp_path / "split", **kw)
    resumed = train(None, episodes=6, out_dir=tmp_path / "split", resume=True, progress=False,
                    device="cpu")
    _same(_rows(resumed), _rows(whole))
    other = train("small", "ppo-batched", 6, 4, tmp_path / "other", **kw)
    assert _rows(other) != _rows(whole)


def test_wall_clock_budget_stops_at_an_episode_boundary_and_resumes(tmp_path):
    out = tmp_path / "wc"
    first = train("small", "ppo-batched", None, 0, out, num_envs=4, options=OPTS,
                  progress=False, wall_clock_s=1e-6, device="cpu")
    assert len(first.metrics) == 1  # the budget is checked after each episode
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["wall_clock_s"] == 1e-6 and cfg["episodes"] is None
    assert cfg["episodes_trained"] == 1 and cfg["wall_s_trained"] > 0
    # a resumed sitting with the same budget has nothing left to do
    same = train(None, out_dir=out, resume=True, progress=False, device="cpu", episodes=None)
    assert len(same.metrics) == 1
    # a larger budget, with an episode bound, continues the same run up to the bound
    more = train(None, episodes=3, out_dir=out, resume=True, progress=False, device="cpu",
                 wall_clock_s=3600.0)
    assert len(more.metrics) == 3 and len(read_metrics(out / "metrics.csv")) == 3
    with pytest.raises(TrainError, match="wall_clock_s must be a number of seconds > 0"):
        train("small", "ppo-batched", None, 0, tmp_path / "bad", wall_clock_s=0)
    with pytest.raises(TrainError, match="give episodes, a wall-clock budget"):
        train("small", "ppo-batched", None, 0, tmp_path / "bad")


def test_cli_wall_clock(tmp_path, capsys):
    out = tmp_path / "cli"
    assert train_main(["--scenario", "small", "--algo", "ppo-batched", "--wall-clock", "0.001",
                       "--num-envs", "4", "--out", str(out), "--no-progress",
                       "--device", "cpu"]) == 0
    assert json.loads((out / "config.json").read_text())["episodes_trained"] == 1
    assert train_main(["--scenario", "small", "--algo", "ppo-batched", "--out",
                       str(tmp_path / "x")]) != 0
    assert "give --episodes N, --wall-clock SECONDS, or both" in capsys.readouterr().err


@pytest.mark.slow
def test_ppo_batched_beats_random_and_the_best_constant_on_small(tmp_path):
    """Defaults as shipped, B = 256 worlds, 60 rounds (307,200 env steps); evaluated
    greedily on seed 12345 (16 rounds x 16 episodes) against the best constant action of
    its own action space (chosen on the selection seed 20000, never the evaluation seed)
    and uniform random actions, paired over the same episodes.

    Measured when written: ppo -26.0, best constant (move toward user 2, split 15 of 17)
    -27.6, paired +1.6 +- 1.1 (95 %); random far below. Asked for: a paired margin over
    the best constant whose 95 % interval lies above 0, and over random above 10."""
    from uavris_agent.actors import ConstantActor, PolicyActor, load_learner, spec_of
    from uavris_agent.baselines import RandomPolicy
    from uavris_agent.episodes import play
    from uavris_agent.protocol import ProtocolSettings, search_constant

    train("small", "ppo-batched", 60, 0, tmp_path / "ppo", num_envs=256, progress=False,
          device="cpu")
    env, actor, algo = load_learner(tmp_path / "ppo", 16)
    assert algo == "ppo-batched"
    best = search_constant(env, ProtocolSettings(num_envs=16))
    learned = play(env, actor, 12345, 16, 16)[0].returns
    const = play(env, ConstantActor(np.array([best["action"]]), 16), 12345, 16, 16)[0].returns
    rand = play(env, PolicyActor(RandomPolicy(spec_of(env, 16)["action_nvec"], seed=5)),
                12345, 16, 16)[0].returns
    d = learned - const
    half = 1.96 * d.std(ddof=1) / np.sqrt(d.size)
    assert d.mean() - half > 0, (learned.mean(), const.mean(), d.mean(), half)
    assert (learned - rand).mean() > 10.0, (learned.mean(), rand.mean())


@pytest.mark.slow
def test_compare_trains_and_tables_ppo_batched(tmp_path):
    """``uavris compare --algos ppo-batched``: trained through ``uavris train``, its slim
    copy (no open rollout) evaluates to the same numbers as the run itself."""
    from uavris_agent import compare as compare_mod

    out = tmp_path / "cmp"
    assert compare_mod.main(["--scenario", "small", "--algos", "ppo-batched", "--seeds", "0,1000",
                             "--rounds", "3", "--num-envs", "8", "--out", str(out),
                             "--no-progress", "--no-plots", "--no-protocol"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert "ppo-batched" in summary["policies"]
    slim = torch.load(out / "checkpoints" / "ppo-batched-seed0" / "checkpoint.pt",
                      weights_only=True)
    assert slim["agent"]["policy"]["rollout"] == {}
    from uavris_agent.train import evaluate

    a = evaluate(out / "runs" / "ppo-batched-seed0", 1, 12345)
    b = evaluate(out / "checkpoints" / "ppo-batched-seed0", 1, 12345)
    _same(_rows(a), _rows(b))


def test_default_threads_every_core_for_ppo_batched_one_otherwise():
    import os

    from uavris_agent.devices import default_threads

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    assert default_threads("ppo-batched") == cores
    assert default_threads("ddqn") == default_threads("ddqn-tuned") == default_threads(None) == 1
