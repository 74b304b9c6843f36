"""dqn.py and double_dqn.py on their own: the targets (7.5)/(7.6), the loss, the buffer, the target update."""

import importlib

import pytest
import torch
from conftest import SPECS, run, scalars

dqn = importlib.import_module("dqn")
double_dqn = importlib.import_module("double_dqn")

# A batch of three transitions, gamma = 0.9: an ordinary one, a terminated one, and one cut by a time limit
# (truncated: stored with terminated = 0, so it bootstraps like the first).
REWARDS = torch.tensor([1.0, 0.5, -1.0])
TERMINATED = torch.tensor([0.0, 1.0, 0.0])
NEXT_OBS = torch.zeros(3, 4)
Q_TARGET_NEXT = torch.tensor([[1.0, 3.0], [2.0, 0.5], [4.0, -1.0]])  # Q_target(s', .)
Q_ONLINE_NEXT = torch.tensor([[5.0, 0.0], [0.0, 1.0], [0.0, 2.0]])  # Q(s', .): argmax 0, 1, 1


def test_dqn_target_is_eq_7_5():
    y = dqn.td_target(lambda s: Q_TARGET_NEXT, REWARDS, NEXT_OBS, TERMINATED, 0.9)
    # y = r + 0.9 * max_a' Q_target(s', a'), no bootstrap at the terminal
    assert torch.allclose(y, torch.tensor([1 + 0.9 * 3, 0.5, -1 + 0.9 * 4]))


def test_double_dqn_target_is_eq_7_6():
    y = double_dqn.td_target(lambda s: Q_ONLINE_NEXT, lambda s: Q_TARGET_NEXT, REWARDS, NEXT_OBS, TERMINATED, 0.9)
    # a~ = argmax_a Q(s', a) = (0, 1, 1); y = r + 0.9 * Q_target(s', a~)
    assert torch.allclose(y, torch.tensor([1 + 0.9 * 1, 0.5, -1 + 0.9 * -1]))


@pytest.mark.parametrize("name", ["dqn", "double_dqn", "dqn_atari", "double_dqn_atari"])
def test_td_loss_is_eq_7_2_on_the_taken_action_and_huber_on_atari(name):
    q_network = lambda s: torch.tensor([[0.0, 2.0], [1.0, 0.0]])  # noqa: E731
    loss, q_value = importlib.import_module(name).td_loss(
        q_network, None, torch.tensor([1, 0]), torch.tensor([2.5, 4.0])
    )
    assert torch.equal(q_value, torch.tensor([2.0, 1.0]))
    if name.endswith("_atari"):  # errors 0.5 (quadratic: 0.5 * 0.5^2) and 3 (linear: 3 - 0.5), averaged
        assert loss.item() == pytest.approx((0.125 + 2.5) / 2)
    else:  # the squared errors 0.5^2 and 3^2, averaged
        assert loss.item() == pytest.approx((0.25 + 9.0) / 2)


@pytest.mark.parametrize("script", ["dqn.py", "double_dqn.py"])
@pytest.mark.parametrize("num_envs", ["1", "3"])
def test_time_limit_is_bootstrapped_not_terminal(script, num_envs, tmp_path):
    # Reward 1 per step forever, cut at 5 steps: Q -> 1 / (1 - 0.9) = 10. Treating the cut as terminal gives
    # 1 / (1 - 0.9 * 0.8) = 3.6; storing the step across an autoreset (reward 0) gives about 8.3.
    args = "--gamma 0.9 --total-timesteps 3000 --learning-starts 200 --train-frequency 1 --target-network-frequency 50"
    args += " --learning-rate 3e-3 --batch-size 32 --eval-episodes 1"
    p = run(script, "--env-id", "tests.envs:ConstantReward-v0", "--num-envs", num_envs, *args.split(), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    final_q = scalars(tmp_path)["losses/q_values"][-1][1]
    assert final_q == pytest.approx(10.0, abs=0.5)


@pytest.mark.parametrize("script", ["dqn.py", "double_dqn.py"])
def test_learning_rate_decays_linearly_to_zero(script, in_process, tmp_path):
    in_process(importlib.import_module(script[: -len(".py")]), [*SPECS[script].tiny, "--learning-rate", "1e-3"])
    logged = scalars(tmp_path)["charts/learning_rate"]
    assert len(logged) >= 4
    for step, lr in logged:
        assert lr == pytest.approx(1e-3 * (1 - step / 1500), rel=1e-5)  # DQN_TINY's budget is 1500 steps


def test_epsilon_decays_linearly_then_stays():
    assert dqn.linear_schedule(1.0, 0.1, 100, 50) == pytest.approx(0.55)
    assert dqn.linear_schedule(1.0, 0.1, 100, 500) == 0.1
