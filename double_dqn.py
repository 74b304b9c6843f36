"""Double DQN: DQN whose target lets the online network pick the next action and the target network score it.

Chapter 7, sections 7.2.6-7.2.7 (eq. 7.6) of ../shared/chapter7-value-based-deep-rl.txt, following
van Hasselt, Guez and Silver, "Deep reinforcement learning with double Q-learning", AAAI 2016.
Everything but the target is dqn.py: the max in DQN's target (7.5) both selects and evaluates the next
action with the same noisy estimate, which biases it upward (7.2.6); decoupling the two removes that bias.

    python double_dqn.py               # CartPole-v1, 50k steps, about a minute on a laptop CPU
    python double_dqn.py --env-id Acrobot-v1 --total-timesteps 200000
    python double_dqn.py --env-id ALE/Breakout-v5 ...  # Atari: see the README for its settings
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
    """save the Q-network to `runs/{run_name}/{exp_name}.pt`"""
    load_model: Optional[str] = None
    """start from the weights saved at this path (with `--total-timesteps 0`: only evaluate them)"""
    eval_episodes: int = 10
    """episodes of the final greedy evaluation (0 skips it)"""

    env_id: str = "CartPole-v1"
    """the id of the environment (any registered id, including `module:EnvName-v0` and Atari's `ALE/Pong-v5`)"""
    total_timesteps: int = 50_000
    """environment steps of training, all environments together"""
    num_envs: int = 1
    """the number of parallel environments"""
    buffer_size: int = 100_000
    """the replay buffer's capacity in transitions"""
    gamma: float = 0.99
    """the discount factor gamma"""
    tau: float = 1.0
    """target update rate: 1.0 copies the Q-network (the chapter's DQN), < 1 is a soft update (7.11)"""
    batch_size: int = 64
    """the mini-batch size sampled from the replay buffer"""
    learning_starts: int = 1_000
    """environment steps before the first gradient step"""
    learning_rate: float = 2e-3
    """the learning rate of the Adam optimizer (its starting value with --anneal-lr)"""
    anneal_lr: bool = True
    """decay the learning rate linearly from `learning-rate` to 0 over `total-timesteps`"""
    target_network_frequency: int = 250
    """environment steps between target network updates"""
    train_frequency: int = 2
    """environment steps between gradient steps"""
    start_e: float = 1.0
    """the starting epsilon of epsilon-greedy exploration"""
    end_e: float = 0.02
    """the final epsilon"""
    exploration_fraction: float = 0.1
    """the fraction of `total-timesteps` over which epsilon decays from start-e to end-e"""


def fail(message: str) -> NoReturn:
    """Refuse bad input: one line on stderr, exit status 2, no traceback."""
    print(f"error: {message}", file=sys.stderr)
    sys.exit(2)


def check_args(args: Args) -> None:
    for name in ("num_envs", "buffer_size", "batch_size", "target_network_frequency", "train_frequency"):
        if getattr(args, name) <= 0:
            fail(f"--{name.replace('_', '-')} must be positive, got {getattr(args, name)}")
    for name in ("learning_starts", "eval_episodes"):
        if getattr(args, name) < 0:
            fail(f"--{name.replace('_', '-')} must not be negative, got {getattr(args, name)}")
    if args.buffer_size < 2 * args.num_envs:  # room for a transition of each env besides an episode's first row
        fail(f"--buffer-size must be at least 2 * --num-envs = {2 * args.num_envs}, got {args.buffer_size}")
    if args.total_timesteps < 0 or (args.total_timesteps == 0 and args.load_model is None):
        fail(f"--total-timesteps must be positive (0 only with --load-model), got {args.total_timesteps}")
    if not 0.0 <= args.gamma <= 1.0:
        fail(f"--gamma must be in [0, 1], got {args.gamma}")
    if not 0.0 < args.tau <= 1.0:
        fail(f"--tau must be in (0, 1], got {args.tau}")
    if not (math.isfinite(args.learning_rate) and args.learning_rate > 0):
        fail(f"--learning-rate must be a positive finite number, got {args.learning_rate}")
    for name in ("start_e", "end_e"):
        if not 0.0 <= getattr(args, name) <= 1.0:
            fail(f"--{name.replace('_', '-')} must be in [0, 1], got {getattr(args, name)}")
    if not 0.0 < args.exploration_fraction <= 1.0:
        fail(f"--exploration-fraction must be in (0, 1], got {args.exploration_fraction}")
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


FRAME_STACK = 4  # an Atari state is the last 4 frames (the remark in 7.2.4)


def is_atari(env_id: str) -> bool:
    """Whether env_id is an Arcade Learning Environment game; ale-py registers them when imported."""
    if env_id not in gym.registry:
        try:
            import ale_py

            gym.register_envs(ale_py)
        except ImportError:
            if env_id.startswith("ALE/") or "NoFrameskip" in env_id:
                fail(f"{env_id} is an Atari game, which needs ale-py: pip install -r requirements-atari.txt")
    return env_id in gym.registry and str(gym.registry[env_id].entry_point).startswith("ale_py")


class AtariLives(gym.Wrapper):
    """Atari's lives. With `episodic` (training only), a lost life ends the agent's episode (terminated) while the
    game goes on, so the values learned count one life's rewards (Mnih et al. 2015). Games whose action 1 is FIRE
    get it pressed at the start of each life (as OpenAI Baselines' and SB3's wrappers do): Breakout waits for it.
    """

    def __init__(self, env, episodic: bool):
        super().__init__(env)
        self.episodic, self.lives, self.life_lost, self.last = episodic, 0, False, None
        self.fire = env.unwrapped.get_action_meanings()[1] == "FIRE"

    def reset(self, **kwargs):
        if self.life_lost:  # the agent's episode was one life: the game goes on from where it stands
            obs, info = self.last
        else:
            obs, info = self.env.reset(**kwargs)
        self.life_lost = False
        if self.fire:
            obs, _, terminated, truncated, info = self.env.step(1)
            if terminated or truncated:  # the game ended on that press (its frame limit): a new game
                obs, info = self.env.reset()
        self.lives = self.env.unwrapped.ale.lives()
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        lives = self.env.unwrapped.ale.lives()
        lost = 0 < lives < self.lives and not (terminated or truncated)  # at 0 lives the game is ending anyway
        self.lives = lives
        if lost and self.episodic:
            self.life_lost, self.last, terminated = True, (obs, info), True
        elif lost and self.fire:
            obs, more, terminated, truncated, info = self.env.step(1)
            reward += more
        return obs, reward, terminated, truncated, info


def make_env(env_id: str, seed: int, video_folder: Optional[str] = None, training: bool = True):
    def thunk():
        atari = is_atari(env_id)
        kwargs = {"frameskip": 1} if atari else {}  # AtariPreprocessing skips the frames itself
        if video_folder is not None:
            env = gym.make(env_id, render_mode="rgb_array", **kwargs)
            env = gym.wrappers.RecordVideo(env, video_folder)
        else:
            env = gym.make(env_id, **kwargs)
        if atari:  # Mnih et al. 2015: up to 30 no-ops at the start, one action per 4 frames, 84x84 grayscale
            env = gym.wrappers.AtariPreprocessing(env, noop_max=30, frame_skip=4, screen_size=84)  # (-v5: sticky)
        # the game's own score, and its length in actions (FIRE presses included), whatever the wrappers below do
        env = gym.wrappers.RecordEpisodeStatistics(env)
        if atari:
            env = AtariLives(env, episodic=training)
            if training:  # rewards clipped to [-1, 1]: the sign of Atari's integer rewards, one scale for all games
                env = gym.wrappers.ClipReward(env, -1, 1)
            # at a reset (in training, at each life) the stack is the first frame 4 times
            env = gym.wrappers.FrameStackObservation(env, FRAME_STACK)
        env.action_space.seed(seed)
        return env

    return thunk


def make_envs(args: Args, video_folder: Optional[str]):
    """The training environments and their first observations, seeded; or a one-line error if they do not fit."""
    try:
        envs = gym.vector.SyncVectorEnv(
            [make_env(args.env_id, args.seed + i, video_folder if i == 0 else None) for i in range(args.num_envs)],
            # Gymnasium >= 1.0: an env that finished is reset by the *next* step() call; no transition ends there.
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
    if not isinstance(envs.single_action_space, gym.spaces.Discrete):
        envs.close()
        fail(
            f"{args.exp_name} needs a Discrete action space, {args.env_id} has {envs.single_action_space}; "
            "for continuous actions use ddpg.py, td3.py or sac_continuous.py"
        )
    if envs.single_action_space.start != 0:  # the network's output i is action i
        envs.close()
        fail(f"{args.exp_name} numbers actions from 0, {args.env_id} has {envs.single_action_space}")
    if not isinstance(envs.single_observation_space, gym.spaces.Box):
        envs.close()
        fail(f"{args.exp_name} needs a Box observation space, {args.env_id} has {envs.single_observation_space}")
    space = envs.single_observation_space
    if len(space.shape) == 3 and (space.dtype != np.uint8 or min(space.shape[1:]) < 36):
        envs.close()  # 36x36: the smallest image that the three convolutions of the Nature DQN CNN fit
        fail(
            f"{args.exp_name} reads 3-D observations as uint8 (frames, height, width) images of at least 36x36 for "
            f"its CNN, {args.env_id} has {space}"
        )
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
    """A FIFO ring of environment steps in preallocated arrays, sampled uniformly (the remark in 7.2.2).

    Each observation is stored once. Row t holds, for every env, what its step t returned: the observation (of a
    stack of frames only the newest, so a 4-frame Atari state costs one frame), the action and reward that led to
    it, `terminated`, and how many steps into its episode it is. A transition is rows t-1 and t of one env, its
    frame stacks rebuilt from the rows before. Only `terminated` is stored: a transition cut by a time limit
    bootstraps from its true next state.
    """

    def __init__(self, capacity, obs_space, num_envs, action_dtype, device, seed, stack=1):
        # capacity transitions in all, and `stack` rows more: the frames that the oldest of them start from
        self.rows = math.ceil(capacity / num_envs) + stack
        self.num_envs, self.stack, self.device = num_envs, stack, device
        frame_shape = obs_space.shape[1:] if stack > 1 else obs_space.shape
        self.frames = np.zeros((self.rows, num_envs, *frame_shape), dtype=obs_space.dtype)
        self.actions = np.zeros((self.rows, num_envs), dtype=action_dtype)
        self.rewards = np.zeros((self.rows, num_envs), dtype=np.float32)
        self.terminated = np.zeros((self.rows, num_envs), dtype=np.float32)
        self.steps = np.zeros((self.rows, num_envs), dtype=np.int32)  # into the episode; 0: its first observation
        self.nbytes = sum(a.nbytes for a in (self.frames, self.actions, self.rewards, self.terminated, self.steps))
        self.pos, self.filled, self.rng = 0, 0, np.random.default_rng(seed)

    def start(self, obs):
        """Store the envs' first observations, those of their reset."""
        self.add(0, 0.0, obs, 0.0, first=np.ones(self.num_envs, dtype=bool))

    def add(self, actions, rewards, next_obs, terminated, first):
        """Store one vector-env step; where first[i], the step only reset env i and next_obs[i] begins an episode."""
        row = self.pos
        self.frames[row] = next_obs[:, -1] if self.stack > 1 else next_obs
        self.actions[row], self.rewards[row], self.terminated[row] = actions, rewards, terminated
        self.steps[row] = np.where(first, 0, self.steps[row - 1] + 1)
        self.pos, self.filled = (row + 1) % self.rows, min(self.filled + 1, self.rows)

    def sample(self, batch_size: int) -> Batch:
        def draw(n):  # the newest rows whose transitions reach back to no overwritten row, and an env for each
            rows = self.filled - 1 if self.filled < self.rows else self.rows - self.stack
            return (self.pos - 1 - self.rng.integers(0, rows, n)) % self.rows, self.rng.integers(0, self.num_envs, n)

        row, env = draw(batch_size)
        while (first := self.steps[row, env] == 0).any():  # an episode's first row ends no transition: draw again
            row[first], env[first] = draw(first.sum())
        # rows row - stack .. row of the env, going back no further than the episode's first row, whose frame
        # FrameStackObservation repeats at a reset; the first `stack` of them are obs, the last `stack` next_obs
        back = np.minimum(np.arange(self.stack, -1, -1), self.steps[row, env][:, None])
        frames = self.frames[(row[:, None] - back) % self.rows, env[:, None]]
        obs, next_obs = (frames[:, :-1], frames[:, 1:]) if self.stack > 1 else (frames[:, 0], frames[:, 1])
        arrays = (obs, self.actions[row, env], self.rewards[row, env], next_obs, self.terminated[row, env])
        return Batch(*(torch.as_tensor(a, device=self.device) for a in arrays))


def make_encoder(obs_shape) -> tuple:
    """The network's body, observation -> features, and its number of features: for a stack of image frames
    (frames, height, width) the Nature DQN CNN of Mnih et al. 2015, for a vector an MLP with layers 120 and 84."""
    if len(obs_shape) != 3:
        return nn.Sequential(
            nn.Flatten(), nn.Linear(int(np.prod(obs_shape)), 120), nn.ReLU(), nn.Linear(120, 84), nn.ReLU()
        ), 84
    cnn = nn.Sequential(
        nn.Conv2d(obs_shape[0], 32, 8, stride=4), nn.ReLU(), nn.Conv2d(32, 64, 4, stride=2), nn.ReLU(),
        nn.Conv2d(64, 64, 3, stride=1), nn.ReLU(), nn.Flatten(),
    )  # fmt: skip
    with torch.no_grad():
        n = cnn(torch.zeros(1, *obs_shape)).shape[1]  # 64 * 7 * 7 for 84x84 frames
    return nn.Sequential(cnn, nn.Linear(n, 512), nn.ReLU()), 512


class QNetwork(nn.Module):
    """Q_theta: S -> R^|A|, one output per action (7.2.3)."""

    def __init__(self, obs_shape, n_actions: int):
        super().__init__()
        self.pixels = len(obs_shape) == 3  # uint8 frames, scaled to [0, 1] here
        self.encoder, features = make_encoder(obs_shape)
        self.head = nn.Linear(features, n_actions)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.encoder(x.float() / 255.0 if self.pixels else x.float()))


def td_target(q_network, target_network, rewards, next_obs, terminated, gamma: float) -> torch.Tensor:
    """(7.6) Double DQN target y = r + gamma * (1 - terminated) * Q_target(s', argmax_a Q(s', a))."""
    with torch.no_grad():
        # (7.6) Double DQN: the online network picks a~, the target network scores it.
        next_action = q_network(next_obs).argmax(dim=1, keepdim=True)
        next_q_value = target_network(next_obs).gather(1, next_action).squeeze(1)
        # Only a true terminal stops the bootstrap; a time limit (truncation) does not (see the buffer).
        return rewards + gamma * (1.0 - terminated) * next_q_value


def td_loss(q_network, obs, actions, target):
    """The regression of (7.2)/(7.4) on one mini-batch; returns the loss and Q(s, a)."""
    q_value = q_network(obs).gather(1, actions.long().unsqueeze(1)).squeeze(1)
    # Huber loss, as in the chapter's listing (7.2.5) and Mnih et al. 2015: 0.5 * (y - Q)^2 for |y - Q| <= 1 and
    # linear beyond, so its gradient is the squared loss's (y - Q) * grad Q of (7.3)-(7.4), clipped to [-1, 1].
    return F.smooth_l1_loss(q_value, target), q_value


def update_target(target: nn.Module, online: nn.Module, tau: float) -> None:
    """(7.11) theta_target <- (1 - tau) theta_target + tau theta, in place; tau = 1 is DQN's hard copy."""
    with torch.no_grad():
        torch._foreach_lerp_(list(target.parameters()), list(online.parameters()), tau)


def linear_schedule(start: float, end: float, duration: float, t: int) -> float:
    return max(end, start + (end - start) * t / duration)


def crossed(step: int, advance: int, every: int) -> int:
    """How many multiples of `every` the step counter passed when it last grew by `advance` to `step`."""
    return step // every - (step - advance) // every


def evaluate(q_network, args: Args, device, video_folder: Optional[str], interrupted) -> list:
    """Episodic returns of the greedy policy argmax_a Q(s, a) on a fresh environment (until Ctrl-C)."""
    env = make_env(args.env_id, args.seed + 10_000, video_folder, training=False)()
    returns = []
    obs, _ = env.reset(seed=args.seed + 10_000)
    while len(returns) < args.eval_episodes and not interrupted:
        with torch.inference_mode():
            action = q_network(torch.as_tensor(obs, device=device).unsqueeze(0)).argmax(dim=1).item()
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

    n_actions = envs.single_action_space.n
    q_network = QNetwork(envs.single_observation_space.shape, n_actions).to(device)
    if args.load_model is not None:
        try:
            q_network.load_state_dict(torch.load(args.load_model, map_location=device))
        except Exception as e:  # not a file of saved weights, or weights of another network
            fail(f"--load-model: {args.load_model} does not fit this network ({str(e).splitlines()[0]})")
    target_network = QNetwork(envs.single_observation_space.shape, n_actions).to(device)
    target_network.load_state_dict(q_network.state_dict())
    if device.type == "cpu" and not q_network.pixels:
        torch.set_num_threads(1)  # a 120-84 MLP's ops are too small to split: more threads only add overhead
    # fused: Adam's step as one call over all the weight tensors instead of a dozen elementwise ops per tensor
    optimizer = torch.optim.Adam(q_network.parameters(), lr=args.learning_rate, fused=True)
    stack = FRAME_STACK if is_atari(args.env_id) else 1
    obs_space = envs.single_observation_space
    rb = ReplayBuffer(args.buffer_size, obs_space, args.num_envs, np.int64, device, args.seed, stack)
    rb.start(obs)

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
    rng = np.random.default_rng(args.seed)
    recent_returns = deque(maxlen=20)
    global_step, updates, start_time, diverged = 0, 0, time.time(), ""
    bar = Progress(args.total_timesteps)
    print(
        f"{args.exp_name}: {args.env_id}, {args.total_timesteps} steps, {device}, logs in runs/{run_name}", flush=True
    )
    network = "Nature DQN CNN" if q_network.pixels else "MLP 120-84"
    print(f"Q-network: {network}; replay buffer: {args.buffer_size} transitions, {rb.nbytes / 1e9:.2f} GB")
    while global_step < args.total_timesteps and not interrupted and not diverged:
        global_step += args.num_envs
        epsilon = linear_schedule(
            args.start_e, args.end_e, args.exploration_fraction * args.total_timesteps, global_step
        )
        # epsilon-greedy: with probability epsilon a uniformly random action, else argmax_a Q(s, a)
        explore = rng.random(args.num_envs) < epsilon
        actions = rng.integers(n_actions, size=args.num_envs)  # an order of magnitude cheaper than space.sample()
        if not explore.all():  # the network runs only when some env acts greedily
            with torch.inference_mode():
                greedy = q_network(torch.as_tensor(obs, device=device)).argmax(dim=1).cpu().numpy()
            actions = np.where(explore, actions, greedy)

        next_obs, rewards, terminations, truncations, infos = envs.step(actions)
        # With NEXT_STEP autoreset, a step of an env that had just finished only resets it: its observation
        # begins an episode, and its (final obs -> first obs) "transition" crosses episodes and is never sampled.
        rb.add(actions, rewards, next_obs, terminations, first=autoreset)
        autoreset = terminations | truncations
        obs = next_obs
        if "episode" in infos:
            for i in np.flatnonzero(infos["_episode"]):
                recent_returns.append(float(infos["episode"]["r"][i]))
                writer.add_scalar("charts/episodic_return", infos["episode"]["r"][i], global_step)
                writer.add_scalar("charts/episodic_length", infos["episode"]["l"][i], global_step)

        if global_step > args.learning_starts:
            if args.anneal_lr:  # large steps while Q is far from its targets, ever smaller ones as the policy settles
                optimizer.param_groups[0]["lr"] = args.learning_rate * (1.0 - global_step / args.total_timesteps)
            for _ in range(crossed(global_step, args.num_envs, args.train_frequency)):
                data = rb.sample(args.batch_size)
                target = td_target(q_network, target_network, data.rewards, data.next_obs, data.terminated, args.gamma)
                loss, q_value = td_loss(q_network, data.obs, data.actions, target)
                if not torch.isfinite(loss):  # stop before a NaN or an infinity reaches the weights
                    diverged = f"the TD loss is {loss.item()} at step {global_step}"
                    break
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
                updates += 1
                if updates % 100 == 0:  # scalars are read back from the device only here
                    writer.add_scalar("losses/td_loss", loss.item(), global_step)
                    writer.add_scalar("losses/q_values", q_value.mean().item(), global_step)
                    writer.add_scalar("charts/epsilon", epsilon, global_step)
                    writer.add_scalar("charts/learning_rate", optimizer.param_groups[0]["lr"], global_step)
                    writer.add_scalar("charts/SPS", int(global_step / (time.time() - start_time)), global_step)
            if crossed(global_step, args.num_envs, args.target_network_frequency):
                update_target(target_network, q_network, args.tau)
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
        torch.save(q_network.state_dict(), model_path)
        print(f"model saved to {model_path}")
    if args.eval_episodes > 0 and not interrupted:
        video_folder = f"videos/{run_name}/eval" if args.capture_video else None
        returns = evaluate(q_network, args, device, video_folder, interrupted)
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
