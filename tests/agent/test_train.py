"""In-process training (uavris_agent.train): run files, exact resume, crash safety,
evaluation, and a statistical check that D-DQN learns on the `small` scenario."""

import json
import math

import numpy as np
import pytest
import torch
from uavris_agent.learner import METRIC_COLUMNS, AgentRun
from uavris_agent.train import (
    CHECKPOINT_NAME,
    CONFIG_NAME,
    CURVE_NAME,
    METRICS_NAME,
    TrainError,
    drive,
    evaluate,
    load_checkpoint,
    read_metrics,
    train,
)
from uavris_common.episode_log import iter_episode
from uavris_sim.runner import SimRun

torch.set_num_threads(1)

# Small and quick: 4 envs x 20 slots = 80 transitions per episode, learning from step 32.
FAST = {"learning_starts": 32, "batch_size": 16, "target_update_every": 20}


def _without_wall(rows):
    """Rows with wall_s dropped and NaN replaced by a marker, comparable with ==."""
    out = []
    for r in rows:
        out.append({k: ("nan" if isinstance(v, float) and math.isnan(v) else v)
                    for k, v in r.items() if k != "wall_s"})
    return out


def test_run_files(tmp_path):
    out = tmp_path / "run"
    res = train("small", "ddqn", 3, 1, out, num_envs=4, options=FAST, progress=False)
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [CONFIG_NAME, METRICS_NAME, CHECKPOINT_NAME, CURVE_NAME])
    cfg = json.loads((out / CONFIG_NAME).read_text())
    assert cfg["algo"] == "ddqn" and cfg["seed"] == 1 and cfg["num_envs"] == 4
    assert cfg["scenario"]["name"] == "small"
    assert cfg["scenario_hash"] == res.config["scenario_hash"]
    assert cfg["agent_config"]["lr_schedule"] == "decaying"
    assert cfg["agent_config"]["learning_starts"] == 32
    for pkg in ("torch", "numpy", "gymnasium", "python"):
        assert cfg["versions"][pkg]
    rows = read_metrics(out / METRICS_NAME)
    assert [r["episode"] for r in rows] == [0, 1, 2]
    assert list(rows[0]) == list(METRIC_COLUMNS)
    assert [r["env_steps"] for r in rows] == [80, 160, 240]
    assert (out / CURVE_NAME).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the checkpoint is plain data: it loads with weights_only=True
    raw = torch.load(out / CHECKPOINT_NAME, weights_only=True)
    assert raw["episodes_done"] == 3 and raw["metrics_rows"] == 3
    assert not (out / (CHECKPOINT_NAME + ".tmp")).exists()


# No RIS and OMA: the world state holds empty arrays (no phases, no NOMA clusters).
NO_RIS_OMA = {"ris.mode": "none", "access.multiple_access": "oma"}


@pytest.mark.parametrize(
    "algo, options, overrides",
    [("ddqn", FAST, None), ("qlearning", None, None), ("dqn", FAST, NO_RIS_OMA)],
)
def test_resume_gives_the_same_metrics(tmp_path, algo, options, overrides):
    """4 episodes in one go == 2 episodes + resume to 4 (all columns but wall_s)."""
    once = tmp_path / "once"
    twice = tmp_path / "twice"
    kw = {"num_envs": 4, "options": options, "overrides": overrides, "progress": False}
    train("small", algo, 4, 2, once, **kw)
    train("small", algo, 2, 2, twice, **kw)
    train(None, None, 4, None, twice, resume=True, progress=False)
    a, b = read_metrics(once / METRICS_NAME), read_metrics(twice / METRICS_NAME)
    assert len(a) == len(b) == 4
    assert _without_wall(a) == _without_wall(b)
    assert json.loads((twice / CONFIG_NAME).read_text())["resumed_at_episodes"] == [2]


def test_crash_keeps_finished_rows_and_resume_recovers(tmp_path, monkeypatch):
    ref = tmp_path / "ref"
    train("small", "ddqn", 5, 3, ref, num_envs=4, options=FAST, progress=False)

    crashed = tmp_path / "crashed"
    original = SimRun.next_episode

    def dying(self):
        if self.episode == 3:  # after 4 finished episodes, before the 5th
            raise RuntimeError("simulated crash")
        return original(self)

    monkeypatch.setattr(SimRun, "next_episode", dying)
    with pytest.raises(RuntimeError, match="simulated crash"):
        train("small", "ddqn", 5, 3, crashed, num_envs=4, options=FAST, progress=False,
              checkpoint_every=3)
    monkeypatch.setattr(SimRun, "next_episode", original)
    # every finished episode's row was flushed; the checkpoint is from episode 3
    assert len(read_metrics(crashed / METRICS_NAME)) == 4
    assert load_checkpoint(crashed / CHECKPOINT_NAME)["episodes_done"] == 3
    res = train(None, None, 5, None, crashed, resume=True, progress=False)
    assert len(res.metrics) == 5
    assert _without_wall(read_metrics(crashed / METRICS_NAME)) == _without_wall(
        read_metrics(ref / METRICS_NAME))


def test_existing_directory_is_refused_unless_forced(tmp_path):
    out = tmp_path / "run"
    train("small", "random", 1, 0, out, num_envs=2, progress=False)
    before = (out / METRICS_NAME).read_bytes()
    with pytest.raises(TrainError, match="not empty"):
        train("small", "static", 1, 0, out, num_envs=2, progress=False)
    assert (out / METRICS_NAME).read_bytes() == before
    (out / "notes.txt").write_text("keep me")
    train("small", "static", 2, 0, out, num_envs=2, progress=False, force=True)
    assert json.loads((out / CONFIG_NAME).read_text())["algo"] == "static"
    assert len(read_metrics(out / METRICS_NAME)) == 2
    assert (out / "notes.txt").read_text() == "keep me"  # --force removes run files only


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"algo": "sarsa"}, "unknown algo"),
        ({"scenario": "no-such-scenario"}, "unknown scenario"),
        ({"overrides": {"ris.mode": "mirror"}}, "ris.mode"),
        ({"options": {"optimizer": "rmsprop"}}, "optimizer"),
        ({"episodes": 0}, "episodes"),
    ],
)
def test_bad_input_writes_nothing(tmp_path, kwargs, match):
    out = tmp_path / "run"
    args = {"scenario": "small", "algo": "ddqn", "episodes": 1, "seed": 0, "out_dir": out,
            "num_envs": 2, "progress": False, **kwargs}
    with pytest.raises(ValueError, match=match):
        train(**args)
    assert not out.exists()


def test_greedy_runs_with_the_aligned_ris(tmp_path):
    out = tmp_path / "greedy"
    res = train("small", "greedy", 1, 0, out, num_envs=2, progress=False)
    cfg = json.loads((out / CONFIG_NAME).read_text())
    assert cfg["auto_overrides"] == {"ris.mode": "aligned"}
    assert cfg["scenario"]["ris"]["mode"] == "aligned"
    # aligned phases are set by the simulator: no phase branches in the action
    assert cfg["spec"]["action_branch_names"] == ["move", "power_0", "power_1"]
    assert math.isnan(res.metrics[0]["lr"]) and math.isnan(res.metrics[0]["loss"])


def test_greedy_keeps_a_control_scenarios_ris_mode(tmp_path):
    # ris-compact-random is the random-phase control: greedy must not turn it into 'aligned'
    out = tmp_path / "greedy-random"
    train("ris-compact-random", "greedy", 1, 0, out, num_envs=2, progress=False)
    cfg = json.loads((out / CONFIG_NAME).read_text())
    assert cfg["auto_overrides"] == {}
    assert cfg["scenario"]["ris"]["mode"] == "random"


def test_evaluate_is_greedy_and_does_not_learn(tmp_path):
    run_dir = tmp_path / "run"
    train("small", "ddqn", 2, 0, run_dir, num_envs=4, options=FAST, progress=False)
    before = load_checkpoint(run_dir / CHECKPOINT_NAME)
    out = tmp_path / "eval"
    res = evaluate(run_dir / CHECKPOINT_NAME, 2, 123, out_dir=out)
    rows = read_metrics(out / METRICS_NAME)
    assert [r["episode"] for r in rows] == [0, 1]
    assert all(r["epsilon"] == 0.0 and math.isnan(r["loss"]) and math.isnan(r["lr"])
               for r in rows)
    assert json.loads((out / "eval.json").read_text())["seed"] == 123
    # same checkpoint, same seed: the same greedy episodes
    again = evaluate(run_dir / CHECKPOINT_NAME, 2, 123)
    assert _without_wall(again.metrics) == _without_wall(res.metrics)
    # the checkpoint is left as it was
    after = load_checkpoint(run_dir / CHECKPOINT_NAME)
    for k, v in before["agent"]["policy"]["online"].items():
        torch.testing.assert_close(after["agent"]["policy"]["online"][k], v)
    with pytest.raises(TrainError, match="own directory"):
        evaluate(run_dir / CHECKPOINT_NAME, 1, 0, out_dir=run_dir, force=True)


def _episode_messages(path):
    return [(m.topic, m.sequence, m.log_time_ns, m.data) for m in iter_episode(path)]


def test_logged_episodes_resume_like_one_go(tmp_path, monkeypatch):
    """4 logged episodes in one go == a run that crashes in episode 3 (checkpoint at 2)
    and is resumed to 4: episode 2 is logged again over its file, episode 3's unfinished
    .part is replaced; same messages, log times and sequence numbers."""
    once, twice = tmp_path / "once", tmp_path / "twice"
    kw = {"num_envs": 2, "options": FAST, "progress": False, "log_episodes": True,
          "run_id": "r-1"}
    train("small", "ddqn", 4, 5, once, **kw)
    original = SimRun.advance

    def dying(self, actions):
        if self.episode == 3 and self.step == 5:
            raise RuntimeError("simulated crash")
        return original(self, actions)

    monkeypatch.setattr(SimRun, "advance", dying)
    with pytest.raises(RuntimeError, match="simulated crash"):
        train("small", "ddqn", 4, 5, twice, checkpoint_every=2, **kw)
    monkeypatch.setattr(SimRun, "advance", original)
    logs = twice / "episodes"
    assert sorted(p.name for p in logs.iterdir()) == [
        "000000.mcap", "000001.mcap", "000002.mcap", "000003.mcap.part"]
    train(None, None, 4, None, twice, resume=True, progress=False, log_episodes=True,
          run_id="r-1")
    names = [f"{ep:06d}.mcap" for ep in range(4)]
    assert sorted(p.name for p in (once / "episodes").iterdir()) == names
    assert sorted(p.name for p in logs.iterdir()) == names
    for name in names:
        a = _episode_messages(once / "episodes" / name)
        assert a and a == _episode_messages(logs / name), name
        states = list(iter_episode(once / "episodes" / name, "/state"))
        assert states and all(m.data["run_id"] == "r-1" for m in states)


def test_bad_run_id_is_refused_before_writing(tmp_path):
    with pytest.raises(TrainError, match="run_id"):
        train("small", "random", 1, 0, tmp_path / "run", num_envs=2, progress=False,
              log_episodes=True, run_id="../escape")
    assert not (tmp_path / "run").exists()


LEARN_SEEDS = (0, 1000, 2000)
LEARN_EPISODES = 30


def _mean_reward_last10(algo, seed):
    sim = SimRun("small", 16, seed, LEARN_EPISODES)
    agent = AgentRun(sim.spec(), algo, None, seed)
    drive(sim, agent, sim.start())
    return float(np.mean([r["reward"] for r in agent.metrics[-10:]]))


def test_ddqn_beats_random_on_small():
    """D-DQN with the paper's settings (Table II: SGD, alpha_0 = 0.1 decaying by eq. (28),
    gamma 0.7, eps 0.1, replay 10000, batch 128; 50-50 MLP, branching head) on `small`
    with the default shaped reward and 16 envs, 30 episodes (9600 transitions), against
    the uniformly random policy on the same seeds. Both sides see the same user walks
    and fading draws per (seed, episode) (the draws are data-independent), so the
    comparison is paired.

    Measured when written (seeds 0, 1000, 2000; mean reward of episodes 20-29):
    D-DQN -41.1 / -38.0 / -40.5, random -53.4 / -52.7 / -50.3: margins 12.3 / 14.8 / 9.9
    (mean 12.3; three more seeds 3000-5000 gave 8.7 / 11.0 / 14.6). The paired per-episode
    difference has a standard deviation of 3-6 (12 on one seed), so a 10-episode mean
    has about 1-4; the test asks for a margin > 3 on every seed and > 6 on average.
    """
    margins = []
    for seed in LEARN_SEEDS:
        margins.append(_mean_reward_last10("ddqn", seed) - _mean_reward_last10("random", seed))
    assert min(margins) > 3.0, margins
    assert float(np.mean(margins)) > 6.0, margins
