"""Stable-Baselines3's DQN, DDPG, TD3 or SAC with the hyperparameters throughput.py gives, timed around learn().

Prints one line, `sps=<environment steps per second>`. Run by throughput.py; not meant to be used alone.
"""

import sys
import time
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
import tyro


@dataclass
class Args:
    algo: str
    env_id: str
    total_timesteps: int
    learning_starts: int
    batch_size: int
    buffer_size: int
    gamma: float
    learning_rate: float
    hidden: tuple[int, ...]
    train_frequency: int = 1
    target_network_frequency: int = 500
    seed: int = 1


def main() -> None:
    args = tyro.cli(Args)
    try:
        import stable_baselines3 as sb3
        from stable_baselines3.common.noise import NormalActionNoise
    except ImportError:
        print(
            "error: stable-baselines3 is not installed: pip install -r benchmarks/requirements-bench.txt",
            file=sys.stderr,
        )
        sys.exit(2)
    env = gym.make(args.env_id)
    common = dict(
        learning_rate=args.learning_rate, buffer_size=args.buffer_size, learning_starts=args.learning_starts,
        batch_size=args.batch_size, gamma=args.gamma, policy_kwargs=dict(net_arch=list(args.hidden)),
        seed=args.seed, device="cpu",
    )  # fmt: skip
    if args.algo == "dqn":
        model = sb3.DQN(
            "MlpPolicy", env, train_freq=args.train_frequency, gradient_steps=1,
            target_update_interval=args.target_network_frequency, exploration_fraction=0.5,
            exploration_final_eps=0.05, **common,
        )  # fmt: skip
    else:
        dim = int(np.prod(env.action_space.shape))
        noise = NormalActionNoise(np.zeros(dim), 0.1 * np.ones(dim))  # in SB3's [-1, 1] action scale
        extra = dict(train_freq=1, gradient_steps=1, tau=0.005, **common)
        if args.algo == "ddpg":
            model = sb3.DDPG("MlpPolicy", env, action_noise=noise, **extra)
        elif args.algo == "td3":
            model = sb3.TD3("MlpPolicy", env, action_noise=noise, policy_delay=2, **extra)
        else:
            model = sb3.SAC("MlpPolicy", env, ent_coef="auto", target_update_interval=1, **extra)
    torch.manual_seed(args.seed)
    start = time.perf_counter()
    model.learn(total_timesteps=args.total_timesteps)
    print(f"sps={args.total_timesteps / (time.perf_counter() - start):.2f}")


if __name__ == "__main__":
    main()
