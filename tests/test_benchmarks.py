"""The experiments under benchmarks/ that back a claim of the chapter."""

import importlib
import os
from concurrent.futures import ThreadPoolExecutor

import gymnasium as gym
import numpy as np
import pytest

maximization_bias = importlib.import_module("benchmarks.maximization_bias")


def test_vanilla_max_overestimates_and_the_split_estimator_does_not():
    vanilla, split, split_vs_picked = maximization_bias.estimation_errors(10, 100, 200, np.random.default_rng(0))
    # the max of 100 noisy means (noise std 1/sqrt(10)) lands well above the true maximum, every time
    assert vanilla.mean() > 0.3 and (vanilla > 0).mean() > 0.95
    # the held-out half scores the picked action without bias; against the true maximum it can only fall short
    assert abs(split_vs_picked.mean()) < 0.1
    assert split.mean() < 0.05 and split.mean() < vanilla.mean() - 0.4


def test_the_bias_shrinks_with_more_samples():
    errors = [maximization_bias.estimation_errors(n, 100, 100, np.random.default_rng(0))[0] for n in (2, 20, 1000)]
    biases = [e.mean() for e in errors]
    assert biases[0] > biases[1] > biases[2] > 0 and biases[2] < 0.05


overestimation = importlib.import_module("benchmarks.overestimation")


def test_obtained_return_per_state_by_hand():
    # two states, reward 1: returns 1 + 0.9 = 1.9 from the first and 1 from the last, mean 1.45
    assert overestimation.discounted_return_per_state(2, 1.0, 0.9) == pytest.approx(1.45)
    # a long episode: 1/(1 - 0.9) = 10 less the tail sum_k 0.9^k / 0.1 = 90 lost at its end, spread over its 2000 states
    assert overestimation.discounted_return_per_state(2000, 1.0, 0.9) == pytest.approx(10.0 - 90 / 2000)


def test_curves_average_each_window():
    logged = {
        "losses/q_values": ([400, 800, 1200], [1.0, 3.0, 8.0]),
        "charts/episodic_length": ([500, 900, 1500], [1, 2, 2]),
        "charts/episodic_return": ([500, 900, 1500], [1.0, 2.0, 2.0]),
    }
    steps, q, g = overestimation.curves(logged, 0.9, 1000, 2000)
    assert steps.tolist() == [1000, 2000] and q.tolist() == [2.0, 8.0]
    # window 1: an episode of 1 state (return 1) and one of 2 states (1.9 and 1), each state weighted once
    assert g[0] == pytest.approx((1 + 1.9 + 1) / 3) and g[1] == pytest.approx(1.45)


def test_curves_count_only_the_states_far_from_a_time_limit_cut():
    # gamma 0.5: gamma^7 <= 1 % < gamma^6, so of an episode cut at its limit of 10 steps the first 3 states count
    logged = {
        "losses/q_values": ([500], [1.0]),
        "charts/episodic_length": ([100, 200], [10, 4]),
        "charts/episodic_return": ([100, 200], [10.0, 4.0]),
    }
    _, _, g = overestimation.curves(logged, 0.5, 1000, 1000, time_limit=10)
    cut = [(1 - 0.5**k) / 0.5 for k in (10, 9, 8)]  # the returns from its first 3 states
    ended = [(1 - 0.5**k) / 0.5 for k in (4, 3, 2, 1)]  # every state of the one that ended
    assert g[0] == pytest.approx((sum(cut) + sum(ended)) / 7)


learning = importlib.import_module("benchmarks.learning")
throughput = importlib.import_module("benchmarks.throughput")


def test_interquartile_mean_and_intervals_by_hand():
    assert learning.iqm([1, 2, 3, 4, 100, 5, 6, 7]) == 4.5  # the middle half: 3, 4, 5, 6
    assert learning.iqm([500.0] * 5) == 500.0 and learning.bootstrap_ci([500.0] * 5) == (500.0, 500.0)
    low, high = learning.bootstrap_ci([100.0, 200.0, 300.0, 400.0, 500.0, 600.0])
    assert 100 <= low < learning.iqm([100.0, 200.0, 300.0, 400.0, 500.0, 600.0]) < high <= 600
    # Wilson's interval for 4 successes of 5: (p + z^2/2n -+ z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n), z = 1.96
    assert learning.wilson_ci(4, 5) == pytest.approx((0.3755, 0.9638), abs=1e-4)
    assert learning.wilson_ci(0, 10)[0] == 0.0 and learning.wilson_ci(10, 10)[1] == 1.0


def test_learning_curve_bins_and_carries_forward():
    logged = {"charts/episodic_return": ([10, 20, 70], [1.0, 3.0, 5.0])}
    steps, values = learning.curve(logged, 100, bins=4)  # stretches (0, 25], (25, 50], (50, 75], (75, 100]
    assert steps.tolist() == [25, 50, 75, 100] and values.tolist() == [2.0, 2.0, 5.0, 5.0]


def test_update_macs_by_hand():
    # DQN on CartPole, batch 128: a 4-120-84-2 network, forward 4*120 + 120*84 + 84*2 = 10728 multiply-adds;
    # the target network's forward plus the online network's forward and backward (twice a forward): 4 forwards
    assert throughput.update_macs(throughput.CASES["dqn.py"]) == 4 * 10728 * 128
    # TD3 on Pendulum, batch 256: critic 4-256-256-1 (66816), actor 3-256-256-1 (66560); per update the target
    # (mu' + 2 Q'), the twin critics (2 x 3 Q) and half an actor update (3 mu + 2 Q)
    assert throughput.update_macs(throughput.CASES["td3.py"]) == int(
        (66560 + 8 * 66816 + (3 * 66560 + 2 * 66816) / 2) * 256
    )


def test_a_run_with_other_flags_is_kept_apart():
    common = importlib.import_module("benchmarks.common")
    plain = common.workdir_of("dqn.py", "ALE/Pong-v5", 1, 1000)
    assert plain.endswith("ALE_Pong-v5__dqn__1__1000")  # the defaults' runs keep their names
    flagged = common.workdir_of("dqn.py", "ALE/Pong-v5", 1, 1000, ("--gamma", "0.99"))
    assert flagged.startswith(plain + "__") and flagged == common.workdir_of(
        "dqn.py", "ALE/Pong-v5", 1, 1000, ("--gamma", "0.99")
    )
    assert flagged != common.workdir_of("dqn.py", "ALE/Pong-v5", 1, 1000, ("--gamma", "0.9"))


def test_two_threads_that_want_the_same_run_share_it(tmp_path, monkeypatch):
    # as two trials of a study with the same flags do: without a lock the second clears the first's folder mid-run
    common = importlib.import_module("benchmarks.common")
    monkeypatch.setattr(common, "RUNS", str(tmp_path))
    flags = ("--learning-starts", "100", "--eval-episodes", "1")
    with ThreadPoolExecutor(2) as pool:
        results = list(pool.map(lambda _: common.default_run("dqn.py", "tests.envs:Bandit-v0", 1, 300, flags), [0, 1]))
    assert results[0] == results[1] and results[0]["eval"] is not None
    (workdir,) = os.listdir(tmp_path)
    assert len(os.listdir(tmp_path / workdir / "runs")) == 1


def test_the_noisy_rewards_task_has_the_q_star_it_states():
    envs = importlib.import_module("benchmarks.envs")
    gamma, q_star = 0.99, envs.NoisyRewardsEnv.true_q(0.99)
    env = gym.make("benchmarks.envs:NoisyRewards-v0")
    env.reset(seed=0)
    n = 20_000
    rewards = np.array([[env.step(a)[1] for _ in range(n)] for a in range(env.action_space.n)])
    # the rewards' means are the stated ones (within 4 standard errors), and Q* solves the Bellman optimality
    # equation Q*(a) = E[r | a] + gamma max_b Q*(b) of a state that only ever leads to itself
    assert np.all(np.abs(rewards.mean(axis=1) - envs.NoisyRewardsEnv.means) < 4 * envs.NoisyRewardsEnv.NOISE / n**0.5)
    assert np.allclose(q_star, envs.NoisyRewardsEnv.means + gamma * q_star.max())
    assert q_star.max() == pytest.approx(1 / (1 - gamma)) and q_star.min() == pytest.approx(99.9)
    # an episode ends only by its time limit: a truncation, never a terminal
    env.reset()
    for t in range(200):
        _, _, terminated, truncated, _ = env.step(0)
        assert not terminated and truncated == (t == 199)


overestimation_mujoco = importlib.import_module("benchmarks.overestimation_mujoco")


def test_a_rollout_from_a_replayed_observation_obtains_the_return_of_the_real_episode():
    """The state rebuilt from an observation (x put at 0) plays on exactly as the real episode did."""
    pytest.importorskip("mujoco")
    import torch

    torch.manual_seed(0)
    policy = torch.nn.Sequential(torch.nn.Linear(11, 3), torch.nn.Tanh())  # a fixed deterministic policy
    with torch.no_grad():
        policy[0].weight.mul_(0.2)  # gentle enough to stay up for a while
    env = gym.make("Hopper-v5")
    obs, _ = env.reset(seed=3)
    for _ in range(5):  # a few steps into the episode, away from the reset state and the x = 0 start
        with torch.no_grad():
            obs, _, terminated, _, _ = env.step(policy(torch.as_tensor(obs, dtype=torch.float32)).numpy())
    assert not terminated and abs(env.unwrapped.data.qvel).max() < 10  # the observation shows the whole state
    assert env.unwrapped.data.qpos[0] != 0
    start, gamma, value, discount = obs.copy(), 0.9, 0.0, 1.0
    for _ in range(30):
        with torch.no_grad():
            obs, reward, terminated, _, _ = env.step(policy(torch.as_tensor(obs, dtype=torch.float32)).numpy())
        value, discount = value + discount * reward, discount * gamma
        if terminated:
            break
    obtained = overestimation_mujoco.obtained_values("Hopper-v5", policy, start[None], gamma, horizon=30)
    assert obtained[0] == pytest.approx(value, rel=1e-6)


cartpole_endings = importlib.import_module("benchmarks.cartpole_endings")


def test_cartpole_endings_tells_the_cart_off_the_track_from_the_pole_down():
    env = gym.make("CartPole-v1")
    assert cartpole_endings.ending(np.array([2.5, 0.0, 0.0, 0.0]), True, env) == "off the track"
    assert cartpole_endings.ending(np.array([-2.5, 0.0, 0.05, 0.0]), True, env) == "off the track"
    assert cartpole_endings.ending(np.array([0.3, 0.0, 0.25, 0.0]), True, env) == "pole fell"
    assert cartpole_endings.ending(np.array([2.5, 0.0, 0.0, 0.0]), False, env) == "time limit"


def test_cartpole_endings_plays_the_actor_it_is_given():
    import torch

    class PushLeft(torch.nn.Module):  # logits that always prefer action 0, the push to the left
        def forward(self, obs):
            return torch.tensor([[5.0, -5.0]]).expand(len(obs), 2)

    greedy = cartpole_endings.play(PushLeft(), greedy=True, episodes=3, seed=0)
    assert [end for _, end, _ in greedy] == ["pole fell"] * 3  # pushed one way, the pole falls the other way first
    assert all(8 <= ret <= 12 for ret, _, _ in greedy) and all(x < 0 for _, _, x in greedy)
    sampled = cartpole_endings.play(PushLeft(), greedy=False, episodes=20, seed=0)  # pi(right) = e^-10: still left
    assert [r for r, _, _ in sampled] == [r for r, _, _ in cartpole_endings.play(PushLeft(), True, 20, 0)]
