"""The maximization-bias experiment of the chapter's remark in 7.2.6: why DQN overestimates and Double DQN does not.

100 actions with true rewards R ~ Unif[0, 1]^100; each action observed n times with noise, r ~ N(R, I).
Method 1 (vanilla, DQN's max): estimate max_a R(a) by max_a of the sample means of all the data.
Method 2 (split, Double DQN's (7.6)): pick a^ = argmax_a on one half of the data, report the other half's mean
of a^. Over 100 repetitions the first comes out clearly above the true maximum; the second does not, since the
half that scores a^ knows nothing of how it was picked. The bias shrinks as n grows and the noise averages out.

    python benchmarks/maximization_bias.py                         # n = 10, table + histogram PNG
    python benchmarks/maximization_bias.py --samples-per-action 100
"""

import os
import sys
from dataclasses import dataclass

import numpy as np
import tyro


@dataclass
class Args:
    samples_per_action: int = 10
    """n, the noisy observations of each action's reward (the split method gives n // 2 to each half)"""
    actions: int = 100
    """the number of actions"""
    repetitions: int = 100
    """independent repetitions of the experiment (a new R each time)"""
    seed: int = 1
    """seed of NumPy's generator"""
    out_dir: str = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
    """where the histogram PNG goes (needs matplotlib: pip install -r benchmarks/requirements-bench.txt)"""


def estimation_errors(n: int, actions: int, repetitions: int, rng: np.random.Generator):
    """Errors (estimate - max_a R(a)) of the vanilla and the split estimator, one per repetition, and the split
    estimator's error against the true reward of the action it picked."""
    vanilla, split, split_vs_picked = [], [], []
    for _ in range(repetitions):
        R = rng.uniform(0.0, 1.0, size=actions)
        r = rng.normal(R, 1.0, size=(n, actions))  # row i: the i-th observation of every action
        best = R.max()
        vanilla.append(r.mean(axis=0).max() - best)  # Method 1: one data set both picks and scores
        half = n // 2
        a_hat = r[:half].mean(axis=0).argmax()  # Method 2: the first half picks a^ ...
        score = r[half:].mean(axis=0)[a_hat]  # ... the second half scores it
        split.append(score - best)
        split_vs_picked.append(score - R[a_hat])
    return np.array(vanilla), np.array(split), np.array(split_vs_picked)


def main() -> None:
    args = tyro.cli(Args)
    if args.samples_per_action < 2 or args.actions < 1 or args.repetitions < 1:
        print("error: --samples-per-action must be >= 2, --actions and --repetitions >= 1", file=sys.stderr)
        sys.exit(2)
    rng = np.random.default_rng(args.seed)
    vanilla, split, split_vs_picked = estimation_errors(args.samples_per_action, args.actions, args.repetitions, rng)
    print(f"{args.actions} actions, R ~ Unif[0, 1], r ~ N(R, 1), n = {args.samples_per_action} per action, "
          f"{args.repetitions} repetitions; error = estimate - max_a R(a)")  # fmt: skip
    print(f"  method 1, vanilla max:      mean {vanilla.mean():+.3f}  std {vanilla.std():.3f}")
    print(f"  method 2, split (Double):   mean {split.mean():+.3f}  std {split.std():.3f}  "
          f"(against R(a^) of the action it picked: mean {split_vs_picked.mean():+.3f})")  # fmt: skip

    print("\nmean error as n grows (same seed):")
    print("      n   vanilla     split")
    for n in (2, 4, 10, 20, 50, 100, 1000):
        v, s, _ = estimation_errors(n, args.actions, args.repetitions, np.random.default_rng(args.seed))
        print(f"  {n:5d}   {v.mean():+.3f}    {s.mean():+.3f}")

    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("\n(no histogram: matplotlib is not installed; pip install -r benchmarks/requirements-bench.txt)")
        return
    os.makedirs(args.out_dir, exist_ok=True)
    path = os.path.join(args.out_dir, "maximization_bias.png")
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    bins = np.linspace(min(vanilla.min(), split.min()), max(vanilla.max(), split.max()), 30)
    ax.hist(vanilla, bins=bins, alpha=0.6, label=f"method 1, vanilla max (mean {vanilla.mean():+.2f})")
    ax.hist(split, bins=bins, alpha=0.6, label=f"method 2, split (mean {split.mean():+.2f})")
    ax.axvline(0.0, color="black", linewidth=1)
    ax.set_xlabel(r"estimate $-\ \max_a R(a)$")
    ax.set_ylabel("repetitions")
    ax.set_title(f"Maximization bias: {args.actions} actions, n = {args.samples_per_action} samples each")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    print(f"\nhistogram: {path}")


if __name__ == "__main__":
    main()
