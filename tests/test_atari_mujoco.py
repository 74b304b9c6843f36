"""The papers' environments: Atari for the discrete scripts, MuJoCo for the continuous ones (the extras
requirements-atari.txt and requirements-mujoco.txt; without them these tests skip)."""

import importlib
import math
import sys

import numpy as np
import pytest
from conftest import SPECS, refused_in_process, run, scalars

DISCRETE = [script for script in SPECS if SPECS[script].discrete]
CONTINUOUS = [script for script in SPECS if not SPECS[script].discrete]
TINY = ["--total-timesteps", "300", "--learning-starts", "100", "--buffer-size", "1000", "--batch-size", "8"]


def needs(package, extra):
    return pytest.importorskip(package, reason=f"needs pip install -r requirements-{extra}.txt")


@pytest.mark.parametrize("script", DISCRETE)
def test_atari_smoke_run_trains_the_cnn(script, tmp_path):
    needs("ale_py", "atari")
    every = "--update-frequency" if script == "sac_discrete.py" else "--train-frequency"
    p = run(script, "--env-id", "ALE/Breakout-v5", *TINY, every, "1", "--eval-episodes", "1", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert "Nature DQN CNN" in p.stdout and "replay buffer: 1000 transitions" in p.stdout
    logged = scalars(tmp_path)
    losses = [tag for tag in SPECS[script].tags if tag.startswith("losses/")]
    for tag in losses:  # 200 gradient steps, 2 logged windows
        assert len(logged[tag]) == 2 and all(math.isfinite(v) for _, v in logged[tag]), tag
    assert len(logged["eval/episodic_return"]) == 1 and "ALE-Breakout-v5__" in str(next(tmp_path.glob("runs/*")))


def test_atari_training_env_ends_an_episode_per_life_and_reports_the_game():
    needs("ale_py", "atari")
    dqn = importlib.import_module("dqn")
    for training in (True, False):
        env = dqn.make_env("ALE/Breakout-v5", 0, training=training)()
        assert env.observation_space.shape == (4, 84, 84) and env.observation_space.dtype == np.uint8
        obs, _ = env.reset(seed=0)
        assert (obs[0] == obs[-1]).all()  # a reset fills the stack with its first frame
        episodes, rewards, games = 0, [], []
        while not games:
            obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
            rewards.append(reward)
            if "episode" in info:
                games.append(float(info["episode"]["r"]))
            if terminated or truncated:
                episodes += 1
                if not games:
                    obs, _ = env.reset()
        # 5 lives: training ends the agent's episode at each, evaluation only with the game; either way the
        # episode statistics are the game's, once per game
        assert episodes == (5 if training else 1)
        if training:
            assert set(rewards) <= {-1.0, 0.0, 1.0}
        else:
            assert games[0] == sum(rewards)
        env.close()


def test_atari_without_ale_py_is_refused_with_a_hint(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ale_py", None)  # `import ale_py` now fails as if it were not installed
    error = refused_in_process("dqn.py", ["--env-id", "ALE/NoSuchGame-v5"], tmp_path, monkeypatch, capsys)
    assert "requirements-atari.txt" in error


@pytest.mark.parametrize("script", DISCRETE)
def test_images_too_small_for_the_cnn_are_refused(script, tmp_path, monkeypatch, capsys):
    error = refused_in_process(script, ["--env-id", "tests.envs:TinyImage-v0"], tmp_path, monkeypatch, capsys)
    assert "(4, 20, 20)" in error and "36x36" in error


@pytest.mark.parametrize("script", CONTINUOUS)
def test_mujoco_smoke_run(script, tmp_path):
    needs("mujoco", "mujoco")
    p = run(script, "--env-id", "Hopper-v5", *TINY, "--eval-episodes", "2", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    logged = scalars(tmp_path)
    for tag in (t for t in SPECS[script].tags if t.startswith("losses/")):
        assert len(logged[tag]) >= 1 and all(math.isfinite(v) for _, v in logged[tag]), tag
    assert len(logged["charts/episodic_return"]) >= 1 and len(logged["eval/episodic_return"]) == 2
