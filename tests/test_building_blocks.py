"""The parts the scripts copy byte for byte, tested in each copy: the buffers, the target update, counting."""

import importlib

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import SCRIPTS


@pytest.fixture(params=SCRIPTS)
def module(request):
    return importlib.import_module(request.param[: -len(".py")])


def test_target_update_hard_and_soft(module):
    online, target = torch.nn.Linear(3, 2), torch.nn.Linear(3, 2)
    before = [p.detach().clone() for p in target.parameters()]
    module.update_target(target, online, 0.25)
    for b, t, o in zip(before, target.parameters(), online.parameters()):
        assert torch.allclose(t, 0.75 * b + 0.25 * o)
    module.update_target(target, online, 1.0)
    for t, o in zip(target.parameters(), online.parameters()):
        assert torch.equal(t, o)


CONTINUOUS = ["ddpg", "td3", "sac_continuous"]  # a ring of whole transitions
DISCRETE = ["dqn", "double_dqn", "sac_discrete"]  # a ring of env steps, each observation stored once


@pytest.fixture(params=CONTINUOUS)
def continuous(request):
    return importlib.import_module(request.param)


@pytest.fixture(params=DISCRETE)
def discrete(request):
    return importlib.import_module(request.param)


def buffer(module, capacity):
    space = gym.spaces.Box(-10, 10, shape=(2,), dtype=np.float32)
    return module.ReplayBuffer(capacity, space, (), np.int64, torch.device("cpu"), seed=0)


def add(rb, start, n, keep=None):
    """Add n transitions numbered start.. as one vector-env step of n envs."""
    k = np.arange(start, start + n)
    obs = np.stack([k, k], axis=1).astype(np.float32)
    keep = np.ones(n, dtype=bool) if keep is None else keep
    rb.add(obs, k, k.astype(np.float32), obs + 0.5, k % 2, keep)


def test_buffer_shapes_and_dtypes(continuous):
    rb = buffer(continuous, 8)
    add(rb, 1, 3)
    b = rb.sample(5)
    assert b.obs.shape == (5, 2) and b.obs.dtype == torch.float32
    assert b.next_obs.shape == (5, 2) and b.actions.shape == (5,) and b.actions.dtype == torch.int64
    assert b.rewards.shape == (5,) and b.terminated.shape == (5,) and b.terminated.dtype == torch.float32
    assert torch.equal(b.next_obs, b.obs + 0.5) and torch.equal(b.rewards, b.actions.float())  # rows stay whole


def test_buffer_samples_only_filled_slots(continuous):
    rb = buffer(continuous, 100)
    add(rb, 1, 3)
    assert rb.size == 3
    assert set(rb.sample(1000).actions.tolist()) == {1, 2, 3}  # never an empty (zero) slot


def test_buffer_wraps_around_fifo(continuous):
    rb = buffer(continuous, 5)
    for start in (1, 4, 7):  # 9 transitions into 5 slots: 1-4 are overwritten
        add(rb, start, 3)
    assert rb.size == 5 and rb.pos == 4
    assert sorted(rb.actions.tolist()) == [5, 6, 7, 8, 9]
    assert set(rb.sample(1000).actions.tolist()) == {5, 6, 7, 8, 9}


def test_buffer_stores_continuous_actions(continuous):
    space = gym.spaces.Box(-10, 10, shape=(2,), dtype=np.float32)
    rb = continuous.ReplayBuffer(4, space, (3,), np.float32, torch.device("cpu"), seed=0)
    actions = np.array([[-1.0, 0.5, 5.0]], dtype=np.float32)
    rb.add(np.ones((1, 2)), actions, np.ones(1), np.ones((1, 2)), np.zeros(1), np.ones(1, dtype=bool))
    b = rb.sample(2)
    assert b.actions.shape == (2, 3) and b.actions.dtype == torch.float32 and torch.equal(b.actions[0], b.actions[1])


def test_buffer_skips_masked_envs(continuous):
    rb = buffer(continuous, 10)
    add(rb, 1, 4, keep=np.array([True, False, True, False]))
    assert rb.size == 2 and rb.actions[:2].tolist() == [1, 3]


def fill(module, capacity, steps, num_envs=3, stack=1):
    """Play `steps` random vector-env steps of tests.envs:Frames-v0 (its 4-frame stacks with stack=4) into a
    buffer as main() does; returns it and {step: the keys of the transitions played at that step}."""
    frames = module.FRAME_STACK if stack > 1 else 1

    def make():
        env = gym.make("tests.envs:Frames-v0")
        return gym.wrappers.FrameStackObservation(env, frames) if frames > 1 else env

    envs = gym.vector.SyncVectorEnv([make] * num_envs, autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP)
    envs.action_space.seed(0)
    obs, _ = envs.reset(seed=0)
    rb = module.ReplayBuffer(capacity, envs.single_observation_space, num_envs, np.int64, torch.device("cpu"), 0, stack)
    rb.start(obs)
    played, autoreset = {}, np.zeros(num_envs, dtype=bool)
    for t in range(steps):
        actions = envs.action_space.sample()
        next_obs, rewards, terminated, truncated, _ = envs.step(actions)
        rb.add(actions, rewards, next_obs, terminated, first=autoreset)
        transitions = zip(obs, actions, rewards, next_obs, terminated)
        played[t] = {key(*transition) for transition, reset in zip(transitions, autoreset) if not reset}
        autoreset, obs = terminated | truncated, next_obs
    return rb, played


def key(obs, action, reward, next_obs, terminated):
    return np.asarray(obs).tobytes(), int(action), float(reward), np.asarray(next_obs).tobytes(), float(terminated)


def sampled(rb, n):
    b = rb.sample(n)
    return [key(*(x[i].numpy() for x in (b.obs, b.actions, b.rewards, b.next_obs, b.terminated))) for i in range(n)]


@pytest.mark.parametrize("stack", [1, 4])
def test_step_buffer_samples_exactly_the_transitions_played(discrete, stack):
    rb, played = fill(discrete, capacity=10_000, steps=200, stack=stack)
    everything = set().union(*played.values())
    # every sample is a transition the envs played (a stack rebuilt as FrameStackObservation built it, never one
    # that crosses a reset), and uniform sampling reaches all of them
    assert set(sampled(rb, 4000)) == everything
    assert len(everything) > 500 and sum(k[4] for k in everything) > 30  # 3 envs, many episodes and terminals


@pytest.mark.parametrize("stack", [1, 4])
def test_step_buffer_wraps_around_fifo(discrete, stack):
    rb, played = fill(discrete, capacity=60, steps=300, stack=stack)  # 3 envs: each keeps its last 20 steps
    assert set(sampled(rb, 4000)) == set().union(*(played[t] for t in range(280, 300)))


def test_step_buffer_shapes_dtypes_and_memory(discrete):
    rb, _ = fill(discrete, capacity=100, steps=10, stack=4)
    b = rb.sample(5)
    assert b.obs.shape == b.next_obs.shape == (5, 4, 2, 3) and b.obs.dtype == torch.uint8
    assert b.actions.shape == (5,) and b.actions.dtype == torch.int64 and b.terminated.dtype == torch.float32
    assert torch.equal(b.obs[:, 1:], b.next_obs[:, :-1])  # consecutive stacks share 3 frames
    # a million Atari transitions: one 84x84 frame each, not two 4-frame stacks (56 GB)
    space = gym.spaces.Box(0, 255, shape=(4, 84, 84), dtype=np.uint8)
    atari = discrete.ReplayBuffer(1_000_000, space, 1, np.int64, torch.device("cpu"), 0, stack=4)
    assert atari.frames.shape == (1_000_004, 1, 84, 84) and 7.0e9 < atari.nbytes < 7.2e9


@pytest.mark.parametrize("name", ["dqn", "double_dqn", "sac_discrete"])
def test_update_counting_with_several_envs(name):
    crossed = importlib.import_module(name).crossed
    # With 3 envs the counter goes 3, 6, 9, ...: an update every 2 steps means 1 or 2 per advance.
    assert [crossed(s, 3, 2) for s in (3, 6, 9, 12)] == [1, 2, 1, 2]
    assert sum(crossed(s, 3, 100) for s in range(3, 3003, 3)) == 30
