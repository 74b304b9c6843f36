"""ddpg.py and td3.py on their own: the targets (7.9) and (7.13)-(7.15), the actor, the delay; and, for every
actor-critic script, truncation and the refusal of its own bad settings."""

import importlib

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import SPECS, count_calls, run, scalars

ddpg = importlib.import_module("ddpg")
td3 = importlib.import_module("td3")

# Three transitions, gamma = 0.9: an ordinary one, a terminated one, one cut by a time limit (terminated = 0).
REWARDS = torch.tensor([1.0, 0.5, -1.0])
TERMINATED = torch.tensor([0.0, 1.0, 0.0])
NEXT_OBS = torch.zeros(3, 4)
LOW, HIGH = torch.tensor([-1.0, 0.0]), torch.tensor([1.0, 4.0])  # unequal bounds: half-ranges 1 and 2


class FixedActor:
    """mu'(s') = fixed actions, with the bounds attributes of the scripts' Actor."""

    def __init__(self, actions):
        self.actions, self.action_low, self.action_high = actions, LOW, HIGH
        self.action_scale = (HIGH - LOW) / 2

    def __call__(self, obs):
        return self.actions


NEXT_ACTIONS = torch.tensor([[0.5, 1.0], [-1.0, 4.0], [0.0, 0.0]])  # the second is on both bounds


def qf1_target(obs, a):
    return a.sum(dim=1)


def qf2_target(obs, a):
    return a.sum(dim=1) + torch.tensor([-1.0, 1.0, 0.5])


def test_ddpg_target_is_eq_7_9():
    y = ddpg.critic_target(FixedActor(NEXT_ACTIONS), qf1_target, REWARDS, NEXT_OBS, TERMINATED, 0.9)
    # Q'(s', mu'(s')) = 1.5, 3.0, 0.0; y = r + 0.9 * Q' except at the terminal
    assert torch.allclose(y, torch.tensor([1 + 0.9 * 1.5, 0.5, -1 + 0.9 * 0.0]))


def test_td3_target_without_noise_takes_the_smaller_critic():
    y = td3.critic_target(
        FixedActor(NEXT_ACTIONS), qf1_target, qf2_target, REWARDS, NEXT_OBS, TERMINATED, 0.9, 0.0, 0.5
    )
    # Q1' = 1.5, 3.0, 0.0 and Q2' = 0.5, 4.0, 0.5: min = 0.5, 3.0, 0.0
    assert torch.allclose(y, torch.tensor([1 + 0.9 * 0.5, 0.5, -1 + 0.9 * 0.0]))


def test_td3_smoothing_noise_is_clipped_scaled_and_the_action_kept_in_bounds():
    # policy_noise 100 makes every draw hit the clip: eps = +-0.5 half-ranges, i.e. +-0.5 and +-1.0 here.
    torch.manual_seed(0)
    signs = torch.randn(3, 2).sign()
    torch.manual_seed(0)
    y = td3.critic_target(
        FixedActor(NEXT_ACTIONS), qf1_target, qf2_target, REWARDS, NEXT_OBS, TERMINATED, 0.9, 100.0, 0.5
    )
    smoothed = torch.minimum(torch.maximum(NEXT_ACTIONS + signs * torch.tensor([0.5, 1.0]), LOW), HIGH)
    expected_q = torch.minimum(qf1_target(None, smoothed), qf2_target(None, smoothed))
    assert torch.allclose(y, REWARDS + 0.9 * (1 - TERMINATED) * expected_q)
    # by hand for the first transition, whose draws with seed 0 are + and -: a~' = (0.5 + 0.5, 1.0 - 1.0) = (1, 0),
    # Q1' = 1, Q2' = 1 - 1 = 0, y = 1 + 0.9 * 0
    assert signs[0].tolist() == [1.0, -1.0] and y[0].item() == pytest.approx(1.0)


@pytest.mark.parametrize("module", [ddpg, td3])
def test_actor_maps_onto_each_dimensions_bounds(module):
    space = gym.spaces.Box(np.array([-1, 0, -5], dtype=np.float32), np.array([1, 2, 5], dtype=np.float32))
    actor = module.Actor((4,), space)
    assert actor.action_scale.tolist() == [1.0, 1.0, 5.0] and actor.action_bias.tolist() == [0.0, 1.0, 0.0]
    actions = actor(torch.randn(2000, 4) * 100).detach()
    assert (actions >= torch.tensor(space.low)).all() and (actions <= torch.tensor(space.high)).all()
    assert (actions[:, 2].max() - actions[:, 2].min()) > 2.0  # the wide dimension uses its wider range


@pytest.mark.parametrize("module", [ddpg, td3])
def test_actor_loss_is_minus_q_and_leaves_the_critic_alone(module):
    space = gym.spaces.Box(-2.0, 2.0, shape=(2,), dtype=np.float32)
    actor, qf1 = module.Actor((3,), space), module.QNetwork((3,), (2,))
    obs = torch.randn(16, 3)
    loss = module.actor_loss(actor, qf1, obs)
    assert loss.item() == pytest.approx(-qf1(obs, actor(obs)).mean().item())  # (7.10) / (7.17)
    loss.backward()
    assert all(p.grad is None for p in qf1.parameters()), "the critic accumulated gradient from the actor loss"
    assert all(p.grad is not None for p in actor.parameters())
    assert all(p.requires_grad for p in qf1.parameters())  # and it is trainable again afterwards


@pytest.mark.parametrize("module, policy_frequency", [(ddpg, 1), (td3, 3)])
def test_actor_and_targets_update_every_n_critic_updates(module, policy_frequency, in_process, monkeypatch):
    events = count_calls(module, monkeypatch)
    args = [*SPECS["td3.py"].tiny, "--eval-episodes", "0", "--policy-frequency", str(policy_frequency)]
    in_process(module, args)
    critics = 2 if module is td3 else 1  # critic_loss calls per critic update
    n_updates = 600 - 200  # budget minus learning starts: one critic update per step
    assert events.count("c") == critics * n_updates
    assert events.count("a") == n_updates // policy_frequency
    # (7.17)-(7.18): after every N critic updates one actor update, then a soft update of every target network
    one_period = "c" * critics * policy_frequency + "a" + "t" * (critics + 1)
    assert "".join(events).startswith(one_period * (n_updates // policy_frequency))


@pytest.mark.parametrize(
    "script, extra",
    [
        ("ddpg.py", ""),
        ("td3.py", "--policy-frequency 1"),
        ("sac_continuous.py", "--no-autotune --alpha 0"),  # alpha = 0: the soft value is the ordinary one
        ("sac_discrete.py", "--no-autotune --alpha 0 --update-frequency 1 --target-network-frequency 1 --q-lr 3e-3"),
    ],
)
def test_time_limit_is_bootstrapped_not_terminal(script, extra, tmp_path):
    # Reward 1 per step forever, cut at 5 steps (continuous: a 3-dimensional action with unequal bounds, checked by
    # the env): Q -> 1 / (1 - 0.9) = 10, not 3.6 (the cut taken as terminal) or 8.3 (a step stored across a reset).
    args = "--gamma 0.9 --total-timesteps 2000 --learning-starts 200 --tau 0.05 --batch-size 32 --eval-episodes 1 "
    p = run(script, "--env-id", SPECS[script].env("ConstantReward"), *(args + extra).split(), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert scalars(tmp_path)["losses/qf1_values"][-1][1] == pytest.approx(10.0, abs=0.5)
