"""Throughput benchmark: steps per second against Stable-Baselines3, and time per update against the compute floor.

For DQN, DDPG, TD3 and SAC the script and SB3's implementation of the same algorithm train with identical
hyperparameters, network sizes, environment and step counts, one after the other (A B A B ...), never two at
once; the ratio of each pair is taken and the median over the pairs reported. Double DQN and discrete SAC have
no SB3 twin and are measured against their compute floor only.

The compute floor of one update: its multiply-adds, counted from the layer shapes and the batch size (forward
passes, backward passes at twice a forward's cost, the target computation, the delayed actor where there is
one), divided by the matrix-multiply throughput measured in this same run on a batch x 256 x 256 product.
The time per update is read from the run's own `charts/SPS` log: the seconds per environment step while
learning (the slope of elapsed time over steps after learning starts), times the steps per update, so it also
holds the environment step and the action selection.

    pip install -r benchmarks/requirements-bench.txt
    python benchmarks/throughput.py                  # all six, 3 pairs each: about 15 minutes on 2 cores
    python benchmarks/throughput.py --scripts td3.py --pairs 5
"""

import os
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field

import numpy as np
import torch
import tyro

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import RESULTS, ROOT, scalars  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))


@dataclass
class Case:
    script: str
    sb3: str  # the SB3 algorithm of the same name, or "" when there is none
    env_id: str
    obs_dim: int
    action_dim: int  # the number of actions for discrete action spaces
    hidden: tuple
    hp: dict  # shared hyperparameters, passed to both sides
    own: list  # flags only the script has (the same settings under its own names)
    steps_per_update: int = 1


# CleanRL's DQN settings on CartPole (issue-level comparison: train every 10 steps, batch 128, 120-84);
# the actor-critics on Pendulum with batch 256, 256-256 networks and one update per step.
DQN_HP = dict(
    env_id="CartPole-v1", total_timesteps=20_000, learning_starts=1_000, batch_size=128, buffer_size=10_000,
    gamma=0.99, learning_rate=2.5e-4,
)  # fmt: skip
DQN_OWN = ["--train-frequency", "10", "--target-network-frequency", "500", "--end-e", "0.05"]
DQN_OWN += ["--exploration-fraction", "0.5", "--learning-rate", "2.5e-4", "--no-anneal-lr"]  # SB3: a constant rate
AC_HP = dict(
    env_id="Pendulum-v1", total_timesteps=3_000, learning_starts=1_000, batch_size=256, buffer_size=1_000_000,
    gamma=0.98, learning_rate=1e-3,
)  # fmt: skip
SAC_DISCRETE_HP, SAC_DISCRETE_OWN = dict(DQN_HP, batch_size=256), ["--update-frequency", "4"]
CASES = {
    "dqn.py": Case("dqn.py", "dqn", "CartPole-v1", 4, 2, (120, 84), DQN_HP, DQN_OWN, 10),
    "double_dqn.py": Case("double_dqn.py", "", "CartPole-v1", 4, 2, (120, 84), DQN_HP, DQN_OWN, 10),
    "ddpg.py": Case("ddpg.py", "ddpg", "Pendulum-v1", 3, 1, (256, 256), AC_HP, ["--learning-rate", "1e-3"]),
    "td3.py": Case("td3.py", "td3", "Pendulum-v1", 3, 1, (256, 256), AC_HP, ["--learning-rate", "1e-3"]),
    "sac_continuous.py": Case(
        "sac_continuous.py", "sac", "Pendulum-v1", 3, 1, (256, 256), AC_HP, ["--policy-lr", "1e-3", "--q-lr", "1e-3"]
    ),
    "sac_discrete.py": Case(
        "sac_discrete.py", "", "CartPole-v1", 4, 2, (256, 256), SAC_DISCRETE_HP, SAC_DISCRETE_OWN, 4
    ),
}


@dataclass
class Args:
    scripts: list[str] = field(default_factory=lambda: list(CASES))
    """the scripts to measure"""
    pairs: int = 3
    """A B pairs per script (runs of the script alone for those without an SB3 twin)"""
    out: str = os.path.join(RESULTS, "throughput.md")
    """where the markdown table goes"""


def mlp_macs(sizes) -> int:
    """Multiply-adds of one forward pass of one sample through an MLP with these layer widths."""
    return sum(a * b for a, b in zip(sizes[:-1], sizes[1:]))


def update_macs(case: Case) -> int:
    """Multiply-adds of one update; a backward pass costs two forwards (input and weight gradients)."""
    o, a, h, b = case.obs_dim, case.action_dim, case.hidden, case.hp["batch_size"]
    q_discrete = mlp_macs([o, *h, a])  # Q: S -> R^|A|, also discrete SAC's actor
    critic = mlp_macs([o + a, *h, 1])  # Q: S x A -> R
    actor = mlp_macs([o, *h, a])
    gaussian = actor + h[-1] * a  # SAC's actor: a mean head and a log-std head
    per_sample = {
        "dqn.py": q_discrete + 3 * q_discrete,  # target network forward; online forward + backward
        "double_dqn.py": 2 * q_discrete + 3 * q_discrete,  # the online network also picks a' on s'
        # target: mu' + Q'; critic forward + backward; actor: mu forward + backward, Q forward + input backward
        "ddpg.py": actor + critic + 3 * critic + 3 * actor + 2 * critic,
        # twin target critics and twin critics; the actor update (as DDPG's, on Q_1) every 2nd update
        "td3.py": actor + 2 * critic + 6 * critic + (3 * actor + 2 * critic) / 2,
        # target: pi + twin Q'; twin critics; actor: pi forward + backward, twin Q forward + input backward
        "sac_continuous.py": gaussian + 2 * critic + 6 * critic + 3 * gaussian + 4 * critic,
        # target: pi + twin Q'; twin critics; actor: pi forward + backward, twin Q forward (no backward)
        "sac_discrete.py": q_discrete + 2 * q_discrete + 6 * q_discrete + 3 * q_discrete + 2 * q_discrete,
    }[case.script]
    return int(per_sample * b)


def matmul_macs_per_second(batch: int, width: int = 256, repeats: int = 2000) -> float:
    """Measured multiply-adds per second of a (batch x width) @ (width x width) product, the updates' typical one."""
    x, w = torch.randn(batch, width), torch.randn(width, width)
    for _ in range(100):
        x @ w
    start = time.perf_counter()
    for _ in range(repeats):
        x @ w
    return batch * width * width * repeats / (time.perf_counter() - start)


def run_ours(case: Case) -> tuple:
    """(overall steps per second, seconds per update while learning) of one run of the script."""
    hp = case.hp
    args = ["--env-id", hp["env_id"], "--total-timesteps", str(hp["total_timesteps"])]
    args += ["--learning-starts", str(hp["learning_starts"]), "--batch-size", str(hp["batch_size"])]
    args += ["--buffer-size", str(hp["buffer_size"]), "--gamma", str(hp["gamma"]), "--eval-episodes", "0"]
    with tempfile.TemporaryDirectory() as cwd:
        p = subprocess.run(
            [sys.executable, os.path.join(ROOT, case.script), *args, *case.own], cwd=cwd, capture_output=True, text=True
        )
        if p.returncode != 0:
            raise SystemExit(f"error: {case.script} failed: {p.stderr.strip().splitlines()[-1]}")
        sps = float(re.findall(r"\| (\d+) SPS \|", p.stdout)[-1])
        (run,) = os.listdir(os.path.join(cwd, "runs"))
        steps, logged_sps = map(np.array, scalars(cwd, {"run_dir": os.path.join("runs", run)})["charts/SPS"])
    elapsed = steps / logged_sps  # the run's own clock at each logged step
    slope = np.polyfit(steps, elapsed, 1)[0]  # seconds per environment step while learning
    return sps, slope * case.steps_per_update


def run_sb3(case: Case) -> float:
    hp = case.hp
    args = ["--algo", case.sb3, "--train-frequency", str(case.steps_per_update), "--target-network-frequency", "500"]
    args += [x for k, v in hp.items() for x in (f"--{k.replace('_', '-')}", str(v))]
    args += ["--hidden", *map(str, case.hidden)]
    p = subprocess.run([sys.executable, os.path.join(HERE, "sb3_baseline.py"), *args], capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"error: SB3 {case.sb3} failed: {p.stderr.strip().splitlines()[-1]}")
    return float(p.stdout.strip().splitlines()[-1].split("=")[1])


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            return next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or platform.machine()


def main() -> None:
    args = tyro.cli(Args)
    unknown = [s for s in args.scripts if s not in CASES]
    if unknown or args.pairs < 1:
        print(f"error: --scripts must be among {', '.join(CASES)} and --pairs >= 1 (got {unknown})", file=sys.stderr)
        sys.exit(2)
    threads = torch.get_num_threads()
    rows = []
    for name in args.scripts:
        case = CASES[name]
        throughput = matmul_macs_per_second(case.hp["batch_size"])
        floor_s = update_macs(case) / throughput
        ours, per_update, theirs = [], [], []
        for i in range(args.pairs):  # A B A B ...: the machine's drift hits both sides alike
            sps, seconds = run_ours(case)
            ours.append(sps)
            per_update.append(seconds)
            line = f"{name} pair {i + 1}: {sps:.0f} SPS, {seconds * 1e3:.2f} ms per update"
            if case.sb3:
                theirs.append(run_sb3(case))
                line += f"; SB3 {case.sb3.upper()} {theirs[-1]:.0f} SPS, ratio {sps / theirs[-1]:.2f}"
            print(line, flush=True)
        ratio = statistics.median(a / b for a, b in zip(ours, theirs)) if theirs else None
        ms = statistics.median(per_update) * 1e3
        sb3_cells = f"{statistics.median(theirs):.0f} | {ratio:.2f}× | " if ratio else "— | — | "
        rows.append(
            f"| `{name}` | {case.env_id}, {case.hp['total_timesteps'] // 1000}k steps, batch {case.hp['batch_size']} "
            f"| {statistics.median(ours):.0f} | {sb3_cells}{update_macs(case) / 1e6:.1f} M | {floor_s * 1e3:.2f} ms "
            f"| {ms:.2f} ms | {floor_s * 1e3 / ms:.0%} |"
        )
        print(rows[-1], flush=True)
    table = "\n".join(
        [
            f"Measured on {cpu_model()}, {os.cpu_count()} cores, {threads} torch threads (SB3, and the scripts but for "
            "the DQN family on a CPU, whose MLP runs on one thread), CPU only; "
            f"{args.pairs} interleaved pairs per script, medians; torch {torch.__version__}.",
            "",
            "| script | run | SPS | SB3 SPS | ratio (median of pairs) | update MACs | compute floor | time per update "
            "| floor / time |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
            *rows,
        ]
    )
    print("\n" + table)
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as f:
        f.write(table + "\n")


if __name__ == "__main__":
    main()
