"""Bugs that leave every formula right but stop learning: the action taken, the exploration's scale, the network that
computes the target. Tiny tasks whose answer is known (tests/envs.py), a few seconds each."""

import importlib

import numpy as np
import pytest
from conftest import SCRIPTS, SPECS, scalars

import tests.envs as envs

# One-step bandits, 1000 steps: with Gymnasium's autoreset every other step only resets, so 500 episodes, learning
# from the 50th.
BANDIT = ["--total-timesteps", "1000", "--learning-starts", "100", "--batch-size", "32", "--buffer-size", "1000"]


@pytest.mark.parametrize("script", SCRIPTS)
def test_the_agent_takes_the_best_action_of_a_bandit(script, in_process, tmp_path):
    # Discrete: only action 1 pays (1 per episode). Continuous: the reward is minus the squared distance from the
    # best action, which lies in a different place of each dimension's range (the best earns 0).
    module = importlib.import_module(script[: -len(".py")])
    # Discrete SAC's alpha starts at 1, where its softmax policy stays near uniform for longer than this budget
    # (about 0.7 of the last 100 episodes on action 1); started at 0.1 it can commit to the best action.
    start = ["--alpha", "0.1"] if script == "sac_discrete.py" else []
    in_process(module, ["--env-id", SPECS[script].env("Bandit"), *BANDIT, *start, "--eval-episodes", "5"])
    logged = scalars(tmp_path)
    evaluation = [value for _, value in logged["eval/episodic_return"]]
    training = [value for step, value in logged["charts/episodic_return"] if step > 800]  # the last 100 episodes
    if SPECS[script].discrete:
        assert evaluation == [1.0] * 5  # the greedy action is the best one (not the worst: argmax, not argmin)
        # and the agent acts on it while it trains: epsilon-greedy or a sampled softmax policy, not its opposite
        assert np.mean(training) > (0.6 if script.startswith("sac") else 0.9), np.mean(training)
    else:
        assert min(evaluation) > -0.05, evaluation  # the deterministic policy found the best action
        # and acts near it while it trains (a uniformly random policy earns -1.75 on average)
        assert np.mean(training) > (-1.0 if script.startswith("sac") else -0.5), np.mean(training)


@pytest.mark.parametrize("script", ["ddpg.py", "td3.py"])
def test_exploration_noise_is_scaled_per_dimension(script, in_process):
    # (7.12) sigma = exploration_noise * each dimension's half-range (1, 1, 5). A learning rate of 1e-9 holds the actor
    # still, so the actions after learning starts spread around one point by the noise alone.
    module = importlib.import_module(script[: -len(".py")])
    envs.BanditBoxEnv.taken.clear()
    args = ["--env-id", "tests.envs:BanditBox-v0", *BANDIT, "--learning-rate", "1e-9", "--exploration-noise", "0.2"]
    in_process(module, [*args, "--eval-episodes", "0"])
    noisy = np.array(envs.BanditBoxEnv.taken[50:])  # the first 50 episodes act uniformly at random
    assert len(noisy) == 450
    assert np.allclose(noisy.std(axis=0), 0.2 * envs.BanditBoxEnv.HALF_RANGE, rtol=0.15), noisy.std(axis=0)


# The target function of each script, the positions of its arguments that must be distinct target networks, and
# those that must be networks an optimizer trains.
TARGETS = {
    "dqn.py": ("td_target", [0], []),
    "double_dqn.py": ("td_target", [1], [0]),  # argument 0 is the online network, which picks the action (7.6)
    "ddpg.py": ("critic_target", [0, 1], []),
    "td3.py": ("critic_target", [0, 1, 2], []),
    "sac_continuous.py": ("critic_target", [1, 2], [0]),  # argument 0 is the current policy: SAC has no target actor
    "sac_discrete.py": ("critic_target", [1, 2], [0]),
}


@pytest.mark.parametrize("script", SCRIPTS)
def test_targets_come_from_target_networks(script, in_process, monkeypatch):
    # An online network is trained by an optimizer, so after its first gradient step its weights hold gradients; a
    # target network never gets one (it only follows, through update_target). Each network handed to the target
    # function in the positions above must be gradient-free at every call.
    # The twins must be two networks (not qf1_target twice), and an online network must be one that is trained.
    module = importlib.import_module(script[: -len(".py")])
    name, positions, online = TARGETS[script]
    with_gradients, calls, trained = [], [], set()
    target_function = getattr(module, name)

    def trained_now(network):
        return any(p.grad is not None for p in network.parameters())

    def watched(*args, **kwargs):
        calls.append(len({id(args[i]) for i in positions}))
        with_gradients.extend(i for i in positions if trained_now(args[i]))
        trained.update(i for i in online if trained_now(args[i]))
        return target_function(*args, **kwargs)

    monkeypatch.setattr(module, name, watched)
    in_process(module, [*SPECS[script].tiny, "--eval-episodes", "0"])
    assert len(calls) > 100 and not with_gradients, f"{name} got a trained network as argument {set(with_gradients)}"
    assert set(calls) == {len(positions)}, f"{name} got one target network twice"
    assert trained == set(online), f"{name}'s argument {set(online) - trained} is never a trained network"


TARGET_NETWORKS = {
    "dqn.py": 1,
    "double_dqn.py": 1,
    "ddpg.py": 2,
    "td3.py": 3,
    "sac_continuous.py": 2,
    "sac_discrete.py": 2,
}


@pytest.mark.parametrize("script", SCRIPTS)
def test_each_target_network_follows_its_own_online_network(script, in_process, monkeypatch):
    # update_target(qf2_target, qf1, tau) would still train: each target must follow one online network, its own.
    module = importlib.import_module(script[: -len(".py")])
    pairs, update_target = set(), module.update_target

    def watched(target, online, tau):
        pairs.add((id(target), id(online)))
        return update_target(target, online, tau)

    monkeypatch.setattr(module, "update_target", watched)
    in_process(module, [*SPECS[script].tiny, "--eval-episodes", "0"])
    targets, onlines = {t for t, _ in pairs}, {o for _, o in pairs}
    assert len(pairs) == len(targets) == len(onlines) == TARGET_NETWORKS[script], pairs
    assert not targets & onlines
