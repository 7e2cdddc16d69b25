"""`uavris train` / `uavris eval`: exit codes, one-line errors, --force, --resume, eval."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from uavris_agent.cli import eval_main, train_main
from uavris_agent.train import read_metrics
from uavris_common.config import load_scenario
from uavris_common.episode_log import read_episode

torch.set_num_threads(1)

FAST = ["--opt", "learning_starts=32", "--opt", "batch_size=16"]


def _train(tmp_path, *extra, out="run", episodes=2):
    argv = ["--scenario", "small", "--algo", "ddqn", "--episodes", str(episodes), "--seed", "0",
            "--out", str(tmp_path / out), "--num-envs", "2", "--no-progress", *FAST, *extra]
    return train_main(argv)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    base = tmp_path_factory.mktemp("cli")
    assert _train(base) == 0
    return base / "run"


def _one_line_error(capsys, *words):
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err, err
    for w in words:
        assert w in err, err
    return err


def test_train_writes_a_run_and_prints_a_summary(trained, capsys):
    assert (trained / "checkpoint.pt").is_file()
    assert len(read_metrics(trained / "metrics.csv")) == 2


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--algo", "sarsa"], ["unknown algo", "sarsa", "ddqn"]),
        (["--scenario", "atlantis"], ["unknown scenario", "atlantis"]),
        (["--set", "ris.mode=mirror"], ["ris.mode"]),
        (["--set", "users.num_users=3"], ["num_users"]),  # odd K with NOMA
        (["--set", "nonsense"], ["--set", "KEY=VALUE"]),
        (["--set", "uav.altitude_m=[1"], ["not valid YAML"]),
        (["--opt", "optimizer=rmsprop"], ["optimizer"]),
        (["--episodes", "many"], ["--episodes"]),
        (["--num-envs", "0"], ["num_envs"]),
    ],
)
def test_bad_train_input_exits_2_with_one_line(tmp_path, capsys, argv, words):
    base = {"--scenario": "small", "--algo": "ddqn", "--episodes": "1", "--seed": "0",
            "--out": str(tmp_path / "bad"), "--num-envs": "2"}
    flags = dict(base)
    extra = []
    i = 0
    while i < len(argv):
        if argv[i] in base:
            flags[argv[i]] = argv[i + 1]
        else:
            extra += argv[i : i + 2]
        i += 2
    full = [x for kv in flags.items() for x in kv] + extra + ["--no-progress"]
    assert train_main(full) == 2
    _one_line_error(capsys, "uavris train", *words)
    assert not (tmp_path / "bad").exists()


def test_existing_run_is_not_overwritten_without_force(trained, capsys):
    before = {p.name: p.read_bytes() for p in trained.iterdir()}
    argv = ["--scenario", "small", "--algo", "random", "--episodes", "1", "--out", str(trained),
            "--no-progress"]
    assert train_main(argv) == 2
    _one_line_error(capsys, "not empty", "--force")
    assert {p.name: p.read_bytes() for p in trained.iterdir()} == before


def test_force_overwrites(tmp_path, capsys):
    assert _train(tmp_path, out="f") == 0
    argv = ["--scenario", "small", "--algo", "static", "--episodes", "3", "--out",
            str(tmp_path / "f"), "--num-envs", "2", "--no-progress", "--force"]
    assert train_main(argv) == 0
    out = capsys.readouterr().out
    assert "trained static on small for 3 episodes" in out
    assert json.loads((tmp_path / "f" / "config.json").read_text())["algo"] == "static"
    assert len(read_metrics(tmp_path / "f" / "metrics.csv")) == 3


def test_log_episodes_writes_one_mcap_per_episode(tmp_path, capsys):
    assert _train(tmp_path, "--log-episodes", out="logged", episodes=2) == 0
    folder = tmp_path / "logged" / "episodes"
    assert sorted(p.name for p in folder.iterdir()) == ["000000.mcap", "000001.mcap"]
    slots = load_scenario("small").episode.length_slots
    for ep in (0, 1):
        summary = read_episode(folder / f"{ep:06d}.mcap")
        # States of steps 0..T, the T actions between them; telemetry and scene per State
        assert summary.message_counts == {"/state": slots + 1, "/action": slots,
                                          "/telemetry": slots + 1, "/scene": slots + 1}
        meta = summary.metadata["episode"]
        assert meta["episode"] == str(ep) and meta["run_id"] == "local"
        assert meta["algorithm"] == "ddqn" and meta["episodes_total"] == "2"
    # --force removes the logs of the run it replaces
    assert _train(tmp_path, "--force", out="logged", episodes=1) == 0
    assert not folder.exists()


def test_resume_continues_the_run(tmp_path, capsys):
    assert _train(tmp_path, out="r", episodes=1) == 0
    assert train_main(["--resume", str(tmp_path / "r"), "--episodes", "3", "--no-progress"]) == 0
    assert len(read_metrics(tmp_path / "r" / "metrics.csv")) == 3
    capsys.readouterr()
    # a resume that contradicts the run is refused
    assert train_main(["--resume", str(tmp_path / "r"), "--episodes", "4", "--algo", "dqn",
                       "--no-progress"]) == 2
    _one_line_error(capsys, "resume", "algo")
    assert train_main(["--resume", str(tmp_path / "nothing"), "--episodes", "4"]) == 2
    _one_line_error(capsys, "not found")


def test_eval_writes_metrics(trained, tmp_path, capsys):
    out = tmp_path / "ev"
    argv = ["--checkpoint", str(trained / "checkpoint.pt"), "--episodes", "2", "--seed", "7",
            "--out", str(out), "--no-progress"]
    assert eval_main(argv) == 0
    assert "evaluated ddqn" in capsys.readouterr().out
    rows = read_metrics(out / "metrics.csv")
    assert [r["episode"] for r in rows] == [0, 1]
    assert (out / "eval.json").is_file()
    # the same folder again is an existing output: refused
    assert eval_main(argv) == 2
    _one_line_error(capsys, "not empty")


def test_eval_bad_checkpoints_exit_2(tmp_path, trained, capsys):
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes((trained / "checkpoint.pt").read_bytes()[:2000])
    garbage = tmp_path / "garbage.pt"
    garbage.write_text("not a checkpoint")
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    for path, word in ((corrupt, "damaged"), (garbage, "damaged"), (foreign, "not a uavris"),
                       (tmp_path / "missing.pt", "not found")):
        assert eval_main(["--checkpoint", str(path), "--episodes", "1", "--seed", "0"]) == 2
        _one_line_error(capsys, "uavris eval", word)
    # a corrupt checkpoint in a run folder also stops --resume
    run = tmp_path / "broken_run"
    run.mkdir()
    (run / "checkpoint.pt").write_bytes(corrupt.read_bytes())
    assert train_main(["--resume", str(run), "--episodes", "3"]) == 2
    _one_line_error(capsys, "damaged")


def test_uavris_command_dispatches(tmp_path):
    """Through the console entry point: exit code 2 and one stderr line, no traceback."""
    exe = Path(sys.executable).with_name("uavris")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "uavris_common.cli"]
    proc = subprocess.run(
        cmd + ["train", "--scenario", "small", "--algo", "nope", "--episodes", "1", "--out",
               str(tmp_path / "x")],
        capture_output=True, text=True, timeout=120, env={**os.environ, "PYTHONWARNINGS": "ignore"},
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "unknown algo 'nope'" in proc.stderr
