"""TD3: twin delayed DDPG, three fixes for DDPG's overestimated and brittle critic.

Chapter 7, section 7.4 (eq. 7.13-7.18) of ../shared/chapter7-value-based-deep-rl.txt, following
Fujimoto, van Hoof and Meger, "Addressing function approximation error in actor-critic methods", ICML 2018.
ddpg.py with (1) twin critics and the smaller of their targets (7.15)-(7.16), (2) the actor and all targets
updated only every `--policy-frequency` critic updates (7.17)-(7.18), and (3) target policy smoothing (7.13)-(7.14).

    python td3.py                      # Pendulum-v1, 20k steps, a few minutes on a laptop CPU
    python td3.py --env-id MountainCarContinuous-v0 --total-timesteps 50000
    tensorboard --logdir runs
"""

import math
import os
import random
import signal
import sys
import time
from collections import deque
from dataclasses import dataclass
from typing import NamedTuple, NoReturn, Optional

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
import tyro
from torch.utils.tensorboard import SummaryWriter


@dataclass
class Args:
    exp_name: str = os.path.basename(__file__)[: -len(".py")]
    """the name of this experiment (part of the run directory's name)"""
    seed: int = 1
    """seed of Python, NumPy, torch, the environments and their action spaces"""
    torch_deterministic: bool = True
    """if toggled, `torch.backends.cudnn.deterministic=True`"""
    cuda: bool = True
    """use the GPU when one is available (falls back to the CPU)"""
    track: bool = False
    """log the run to Weights & Biases (needs `pip install -r requirements-track.txt`)"""
    wandb_project_name: str = "value-based-deep-rl"
    """the W&B project name"""
    wandb_entity: Optional[str] = None
    """the W&B entity (team)"""
    capture_video: bool = False
    """record videos of the agent to `videos/{run_name}/` (needs `pip install -r requirements-video.txt`)"""
    save_model: bool = False
    """save the actor and the critics to `runs/{run_name}/{exp_name}.pt`"""
    load_model: Optional[str] = None
    """start from the weights saved at this path (with `--total-timesteps 0`: only evaluate them)"""
    eval_episodes: int = 10
    """episodes of the final greedy evaluation (0 skips it)"""

    env_id: str = "Pendulum-v1"
    """the id of the environment (any registered id, including `module:EnvName-v0`)"""
    total_timesteps: int = 20_000
    """environment steps of training, all environments together"""
    num_envs: int = 1
    """the number of parallel environments"""
    buffer_size: int = 1_000_000
    """the replay buffer's capacity in transitions"""
    gamma: float = 0.98
    """the discount factor gamma"""
    tau: float = 0.005
    """target smoothing coefficient of the soft update (7.11)"""
    batch_size: int = 256
    """the mini-batch size sampled from the replay buffer"""
    learning_starts: int = 1_000
    """environment steps of uniformly random actions before the first gradient step"""
    learning_rate: float = 1e-3
    """the learning rate of the actor's and the critic's Adam optimizers"""
    exploration_noise: float = 0.1
    """standard deviation of the Gaussian exploration noise (7.12), as a fraction of each dimension's half-range"""
    policy_frequency: int = 2
    """critic updates per actor update and target update: the delay of (7.17)-(7.18)"""
    policy_noise: float = 0.2
    """standard deviation of the target policy smoothing noise (7.13), as a fraction of each dimension's half-range"""
    noise_clip: float = 0.5
    """the smoothing noise is clipped to +-noise_clip, as a fraction of each dimension's half-range"""


def fail(message: str) -> NoReturn:
    """Refuse bad input: one line on stderr, exit status 2, no traceback."""
    print(f"error: {message}", file=sys.stderr)
    sys.exit(2)


def check_args(args: Args) -> None:
    for name in ("num_envs", "buffer_size", "batch_size", "policy_frequency"):
        if getattr(args, name) <= 0:
            fail(f"--{name.replace('_', '-')} must be positive, got {getattr(args, name)}")
    for name in ("learning_starts", "eval_episodes"):
        if getattr(args, name) < 0:
            fail(f"--{name.replace('_', '-')} must not be negative, got {getattr(args, name)}")
    if args.total_timesteps < 0 or (args.total_timesteps == 0 and args.load_model is None):
        fail(f"--total-timesteps must be positive (0 only with --load-model), got {args.total_timesteps}")
    if not 0.0 <= args.gamma <= 1.0:
        fail(f"--gamma must be in [0, 1], got {args.gamma}")
    if not 0.0 < args.tau <= 1.0:
        fail(f"--tau must be in (0, 1], got {args.tau}")
    if not (math.isfinite(args.learning_rate) and args.learning_rate > 0):
        fail(f"--learning-rate must be a positive finite number, got {args.learning_rate}")
    for name in ("exploration_noise", "policy_noise", "noise_clip"):
        if not (math.isfinite(getattr(args, name)) and getattr(args, name) >= 0):
            fail(f"--{name.replace('_', '-')} must be a finite number >= 0, got {getattr(args, name)}")
    if args.load_model is not None and not os.path.isfile(args.load_model):
        fail(f"--load-model: no such file: {args.load_model}")
    if args.capture_video:
        try:
            import moviepy  # noqa: F401
        except ImportError:
            fail("--capture-video needs moviepy: pip install -r requirements-video.txt")
    if args.track:
        try:
            import wandb  # noqa: F401
        except ImportError:
            fail("--track needs wandb: pip install -r requirements-track.txt")


def make_env(env_id: str, seed: int, video_folder: Optional[str] = None):
    def thunk():
        if video_folder is not None:
            env = gym.make(env_id, render_mode="rgb_array")
            env = gym.wrappers.RecordVideo(env, video_folder)
        else:
            env = gym.make(env_id)
        env = gym.wrappers.RecordEpisodeStatistics(env)
        env.action_space.seed(seed)
        return env

    return thunk


def make_envs(args: Args, video_folder: Optional[str]):
    """The training environments and their first observations, seeded; or a one-line error if they do not fit."""
    try:
        envs = gym.vector.SyncVectorEnv(
            [make_env(args.env_id, args.seed + i, video_folder if i == 0 else None) for i in range(args.num_envs)],
            # Gymnasium >= 1.0: an env that finished is reset by the *next* step() call; main() skips that step.
            autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP,
        )
    except gym.error.DependencyNotInstalled as e:
        fail(f"{args.env_id} needs a package that is not installed: {e}")
    except ModuleNotFoundError as e:  # no such module in `module:EnvName-v0`, or a package the environment imports
        if e.name is not None and e.name.split(".")[0] not in args.env_id:
            fail(f"{args.env_id} needs a package that is not installed: {e}")
        fail(f"unknown environment id {args.env_id!r} ({type(e).__name__}: {e})")
    except (gym.error.Error, AttributeError) as e:
        fail(f"unknown environment id {args.env_id!r} ({type(e).__name__}: {e})")
    space = envs.single_action_space
    if not (isinstance(space, gym.spaces.Box) and np.isfinite(space.low).all() and np.isfinite(space.high).all()):
        envs.close()
        fail(
            f"{args.exp_name} needs a Box action space with finite bounds, {args.env_id} has {space}; "
            "for discrete actions use dqn.py, double_dqn.py or sac_discrete.py"
        )
    if not isinstance(envs.single_observation_space, gym.spaces.Box):
        envs.close()
        fail(f"{args.exp_name} needs a Box observation space, {args.env_id} has {envs.single_observation_space}")
    envs.action_space.seed(args.seed)
    try:
        obs, _ = envs.reset(seed=args.seed)  # env i is seeded with seed + i
    except gym.error.DependencyNotInstalled as e:  # rendering for --capture-video starts here
        envs.close()
        fail(f"{args.env_id} needs a package that is not installed: {e}")
    return envs, obs


class Batch(NamedTuple):
    obs: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    next_obs: torch.Tensor
    terminated: torch.Tensor


class ReplayBuffer:
    """A FIFO ring of transitions in preallocated arrays, sampled uniformly (the remark in 7.2.2).

    Only `terminated` is stored: a transition cut by a time limit bootstraps from its true next state.
    """

    def __init__(self, capacity, obs_space, action_shape, action_dtype, device, seed):
        self.capacity, self.device, self.pos, self.size = capacity, device, 0, 0
        self.obs = np.zeros((capacity, *obs_space.shape), dtype=obs_space.dtype)
        self.next_obs = np.zeros((capacity, *obs_space.shape), dtype=obs_space.dtype)
        self.actions = np.zeros((capacity, *action_shape), dtype=action_dtype)
        self.rewards = np.zeros(capacity, dtype=np.float32)
        self.terminated = np.zeros(capacity, dtype=np.float32)
        self.rng = np.random.default_rng(seed)

    def add(self, obs, actions, rewards, next_obs, terminated, keep):
        """Store transition i of each vector-env step for which keep[i] is true."""
        for i in np.flatnonzero(keep):
            self.obs[self.pos] = obs[i]
            self.actions[self.pos] = actions[i]
            self.rewards[self.pos] = rewards[i]
            self.next_obs[self.pos] = next_obs[i]
            self.terminated[self.pos] = terminated[i]
            self.pos = (self.pos + 1) % self.capacity
            self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int) -> Batch:
        idx = self.rng.integers(0, self.size, size=batch_size)
        arrays = (self.obs, self.actions, self.rewards, self.next_obs, self.terminated)
        return Batch(*(torch.as_tensor(a[idx], device=self.device) for a in arrays))


class Actor(nn.Module):
    """The deterministic policy mu: S -> A (7.3.2); tanh keeps each action dimension inside its own bounds."""

    def __init__(self, obs_shape, action_space: gym.spaces.Box):
        super().__init__()
        self.net = nn.Sequential(
            nn.Flatten(), nn.Linear(int(np.prod(obs_shape)), 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(),
            nn.Linear(256, int(np.prod(action_space.shape))), nn.Tanh(),
        )  # fmt: skip
        # Per-dimension bounds, not low[0]/high[0]: a = bias + scale * tanh(.) maps (-1, 1) onto (low, high).
        self.register_buffer("action_low", torch.as_tensor(action_space.low, dtype=torch.float32))
        self.register_buffer("action_high", torch.as_tensor(action_space.high, dtype=torch.float32))
        self.register_buffer("action_scale", (self.action_high - self.action_low) / 2)
        self.register_buffer("action_bias", (self.action_high + self.action_low) / 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.action_bias + self.action_scale * self.net(x.float())


class QNetwork(nn.Module):
    """The critic Q: S x A -> R (7.3.2)."""

    def __init__(self, obs_shape, action_shape):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(int(np.prod(obs_shape)) + int(np.prod(action_shape)), 256), nn.ReLU(),
            nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, 1),
        )  # fmt: skip

    def forward(self, x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([x.float().flatten(1), a], dim=1)).squeeze(1)


def critic_target(
    actor_target, qf1_target, qf2_target, rewards, next_obs, terminated, gamma: float, policy_noise, noise_clip
) -> torch.Tensor:
    """(7.13)-(7.15) y = r + gamma * (1 - terminated) * min_i Q_i'(s', a~'), a~' = Clip_A(mu'(s') + eps)."""
    with torch.no_grad():
        next_action = actor_target(next_obs)
        # (7.13) target policy smoothing: eps ~ N(0, policy_noise^2) clipped to +-noise_clip, in half-ranges
        noise = (torch.randn_like(next_action) * policy_noise).clamp(-noise_clip, noise_clip)
        # (7.14) a~' = Clip_A(mu'(s') + eps), per action dimension
        next_action = (next_action + noise * actor_target.action_scale).clamp(
            actor_target.action_low, actor_target.action_high
        )
        # (7.15) the smaller of the twin target critics counters the overestimation of a single one
        min_qf_next_target = torch.min(qf1_target(next_obs, next_action), qf2_target(next_obs, next_action))
        # Only a true terminal stops the bootstrap; a time limit (truncation) does not (see the buffer).
        return rewards + gamma * (1.0 - terminated) * min_qf_next_target


def critic_loss(qf, obs, actions, target):
    """(7.16) L_C(Q_i) = (y - Q_i(s, a))^2, averaged over the mini-batch; returns the loss and Q_i(s, a)."""
    q_value = qf(obs, actions)
    return F.mse_loss(q_value, target), q_value


def actor_loss(actor, qf1, obs) -> torch.Tensor:
    """(7.17) L_A(mu) = -Q_1(s, mu(s)), the critic held fixed."""
    qf1.requires_grad_(False)  # the critic's weights take no gradient from this loss (none is even computed)
    loss = -qf1(obs, actor(obs)).mean()
    qf1.requires_grad_(True)
    return loss


def update_target(target: nn.Module, online: nn.Module, tau: float) -> None:
    """(7.11) theta_target <- (1 - tau) theta_target + tau theta, in place; tau = 1 is DQN's hard copy."""
    with torch.no_grad():
        torch._foreach_lerp_(list(target.parameters()), list(online.parameters()), tau)


def evaluate(actor, args: Args, device, video_folder: Optional[str], interrupted) -> list:
    """Episodic returns of the deterministic policy mu(s), without exploration noise, on a fresh environment."""
    env = make_env(args.env_id, args.seed + 10_000, video_folder)()
    returns = []
    obs, _ = env.reset(seed=args.seed + 10_000)
    while len(returns) < args.eval_episodes and not interrupted:
        with torch.inference_mode():
            action = actor(torch.as_tensor(obs, device=device).unsqueeze(0))[0].cpu().numpy()
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            returns.append(float(info["episode"]["r"]))
            obs, _ = env.reset()
    env.close()
    return returns


class Progress:
    """Steps done, recent episodic return, SPS and time left: redrawn in place on a terminal, else every 10%."""

    def __init__(self, total: int):
        self.total, self.start, self.last_draw, self.next_line = total, time.time(), 0.0, total / 10
        self.interactive = sys.stdout.isatty()

    def update(self, step: int, recent_returns) -> None:
        now = time.time()
        if self.interactive and now - self.last_draw > 0.5:
            print("\r\033[K" + self.line(step, recent_returns, now), end="", flush=True)
            self.last_draw = now
        elif not self.interactive and step >= self.next_line:
            print(self.line(step, recent_returns, now), flush=True)
            self.next_line += self.total / 10

    def line(self, step: int, recent_returns, now: float) -> str:
        sps = step / max(now - self.start, 1e-9)
        recent = f"{np.mean(recent_returns):.1f}" if recent_returns else "-"
        return f"step {step}/{self.total} | return {recent} | {sps:.0f} SPS | {(self.total - step) / sps:.0f}s left"

    def close(self) -> None:
        if self.interactive:
            print()


def main() -> None:
    args = tyro.cli(Args)
    check_args(args)
    run_name = f"{args.env_id.replace('/', '-')}__{args.exp_name}__{args.seed}__{int(time.time())}"
    envs, obs = make_envs(args, f"videos/{run_name}" if args.capture_video else None)

    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")

    obs_shape, action_space = envs.single_observation_space.shape, envs.single_action_space
    actor = Actor(obs_shape, action_space).to(device)
    qf1 = QNetwork(obs_shape, action_space.shape).to(device)
    qf2 = QNetwork(obs_shape, action_space.shape).to(device)
    if args.load_model is not None:
        try:
            saved = torch.load(args.load_model, map_location=device)
            actor.load_state_dict(saved["actor"])
            qf1.load_state_dict(saved["qf1"])
            qf2.load_state_dict(saved["qf2"])
        except Exception as e:  # not a file of saved weights, or weights of another network
            fail(f"--load-model: {args.load_model} does not fit this network ({str(e).splitlines()[0]})")
    # Six networks (7.4.1): mu, Q_1 and Q_2, and target copies mu', Q_1' and Q_2' that start equal to them.
    actor_target = Actor(obs_shape, action_space).to(device)
    actor_target.load_state_dict(actor.state_dict())
    qf1_target = QNetwork(obs_shape, action_space.shape).to(device)
    qf1_target.load_state_dict(qf1.state_dict())
    qf2_target = QNetwork(obs_shape, action_space.shape).to(device)
    qf2_target.load_state_dict(qf2.state_dict())
    # fused: Adam's step as one call over all the weight tensors instead of a dozen elementwise ops per tensor
    q_optimizer = torch.optim.Adam([*qf1.parameters(), *qf2.parameters()], lr=args.learning_rate, fused=True)
    actor_optimizer = torch.optim.Adam(actor.parameters(), lr=args.learning_rate, fused=True)
    rb = ReplayBuffer(
        args.buffer_size, envs.single_observation_space, action_space.shape, np.float32, device, args.seed
    )

    if args.track:
        import wandb

        wandb.init(
            project=args.wandb_project_name,
            entity=args.wandb_entity,
            config=vars(args),
            name=run_name,
            sync_tensorboard=True,
            save_code=True,
        )
    writer = SummaryWriter(f"runs/{run_name}")
    writer.add_text(
        "hyperparameters", "|param|value|\n|-|-|\n" + "\n".join(f"|{k}|{v}|" for k, v in vars(args).items())
    )
    model_path = f"runs/{run_name}/{args.exp_name}.pt"

    interrupted = []  # Ctrl-C: the loop stops after the current step, so nothing is cut off halfway

    def on_ctrl_c(signum, frame):
        interrupted.append(signum)
        signal.signal(signal.SIGINT, signal.default_int_handler)  # a second Ctrl-C stops at once

    signal.signal(signal.SIGINT, on_ctrl_c)
    autoreset = np.zeros(args.num_envs, dtype=bool)
    recent_returns = deque(maxlen=20)
    global_step, updates, start_time, diverged = 0, 0, time.time(), ""
    policy_loss = torch.zeros(())
    bar = Progress(args.total_timesteps)
    print(
        f"{args.exp_name}: {args.env_id}, {args.total_timesteps} steps, {device}, logs in runs/{run_name}", flush=True
    )
    while global_step < args.total_timesteps and not interrupted and not diverged:
        global_step += args.num_envs
        if global_step <= args.learning_starts:
            actions = envs.action_space.sample()
        else:
            with torch.inference_mode():
                action = actor(torch.as_tensor(obs, device=device))
                # (7.12) a = Clip_A[mu(s) + xi], xi ~ N(0, sigma^2), sigma = exploration_noise * half-range per dim
                action += torch.randn_like(action) * actor.action_scale * args.exploration_noise
                actions = action.clamp(actor.action_low, actor.action_high).cpu().numpy()

        next_obs, rewards, terminations, truncations, infos = envs.step(actions)
        # With NEXT_STEP autoreset, a step of an env that had just finished only resets it: its
        # (final obs -> first obs) "transition" crosses episodes and is never stored.
        rb.add(obs, actions, rewards, next_obs, terminations, keep=~autoreset)
        autoreset = terminations | truncations
        obs = next_obs
        if "episode" in infos:
            for i in np.flatnonzero(infos["_episode"]):
                recent_returns.append(float(infos["episode"]["r"][i]))
                writer.add_scalar("charts/episodic_return", infos["episode"]["r"][i], global_step)
                writer.add_scalar("charts/episodic_length", infos["episode"]["l"][i], global_step)

        if global_step > args.learning_starts:
            for _ in range(args.num_envs):  # one gradient step per environment step
                data = rb.sample(args.batch_size)
                target = critic_target(
                    actor_target, qf1_target, qf2_target, data.rewards, data.next_obs, data.terminated, args.gamma,
                    args.policy_noise, args.noise_clip,
                )  # fmt: skip
                qf1_loss, qf1_value = critic_loss(qf1, data.obs, data.actions, target)
                qf2_loss, qf2_value = critic_loss(qf2, data.obs, data.actions, target)  # (7.16)
                if not torch.isfinite(qf1_loss + qf2_loss):  # stop before a NaN or an infinity reaches the weights
                    diverged = f"the critic loss is {(qf1_loss + qf2_loss).item()} at step {global_step}"
                    break
                q_optimizer.zero_grad()
                (qf1_loss + qf2_loss).backward()
                q_optimizer.step()
                updates += 1
                if updates % args.policy_frequency == 0:  # (7.17)-(7.18) delayed: every N critic updates
                    policy_loss = actor_loss(actor, qf1, data.obs)
                    actor_optimizer.zero_grad()
                    policy_loss.backward()
                    actor_optimizer.step()
                    update_target(actor_target, actor, args.tau)  # (7.18)
                    update_target(qf1_target, qf1, args.tau)
                    update_target(qf2_target, qf2, args.tau)
                if updates % 100 == 0:  # scalars are read back from the device only here
                    writer.add_scalar("losses/qf1_loss", qf1_loss.item(), global_step)
                    writer.add_scalar("losses/qf1_values", qf1_value.mean().item(), global_step)
                    writer.add_scalar("losses/qf2_loss", qf2_loss.item(), global_step)
                    writer.add_scalar("losses/qf2_values", qf2_value.mean().item(), global_step)
                    writer.add_scalar("losses/actor_loss", policy_loss.item(), global_step)
                    writer.add_scalar("charts/SPS", int(global_step / (time.time() - start_time)), global_step)
        bar.update(global_step, recent_returns)
    bar.close()
    envs.close()
    if diverged:
        writer.close()
        print(
            f"error: {diverged}; training stopped (try a lower --learning-rate); logs in runs/{run_name}",
            file=sys.stderr,
        )
        sys.exit(1)

    if args.save_model:
        torch.save({"actor": actor.state_dict(), "qf1": qf1.state_dict(), "qf2": qf2.state_dict()}, model_path)
        print(f"model saved to {model_path}")
    if args.eval_episodes > 0 and not interrupted:
        video_folder = f"videos/{run_name}/eval" if args.capture_video else None
        returns = evaluate(actor, args, device, video_folder, interrupted)
        if not interrupted:
            for i, episodic_return in enumerate(returns):
                writer.add_scalar("eval/episodic_return", episodic_return, i)
            print(f"eval: mean_return={np.mean(returns):.2f} std={np.std(returns):.2f} episodes={len(returns)}")
    writer.close()
    if interrupted:
        saved = f", model in {model_path}" if args.save_model else ""
        print(f"interrupted at step {global_step}: logs in runs/{run_name}{saved}", file=sys.stderr)
        sys.exit(130)


if __name__ == "__main__":
    main()
