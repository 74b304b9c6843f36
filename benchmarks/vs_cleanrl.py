"""Learning against CleanRL: the same algorithm, the same hyperparameters, the same seeds, side by side.

DDPG, TD3 and SAC on HalfCheetah-v4 for 100k steps (random actions for the first 10k), and DQN and Double DQN on
CartPole-v1 for 500k steps, each given CleanRL's own defaults, beside CleanRL's ddpg_continuous_action.py,
td3_continuous_action.py, sac_continuous_action.py and dqn.py, run unchanged by a virtual environment of their own
(benchmarks/cleanrl_baseline.md says how to make it). One torch thread per run.

Two measures, the same on both sides:
- the training return: the mean return of the last 10 training episodes finished by each mark (every fifth of the
  budget), read from `charts/episodic_return`, which both sides log; it is what CleanRL's own benchmarks report;
- the final evaluation: 10 episodes of the final policy without exploration (the actor's action, the squashed
  Gaussian's median, the greedy action), with our scripts' evaluation code for both sides. CleanRL's scripts evaluate
  nothing on their own: a launcher runs each one unchanged (runpy) and saves its final networks, which our script of
  the same algorithm loads (`--load-model`, `--total-timesteps 0`) and evaluates on the seed of the run.

Every run is cached as it finishes (benchmarks/results/runs/), so the study resumes where it stopped; our runs also
take a checkpoint every tenth of their budget, and one cut short goes on from it (CleanRL's start again). Writes, under
benchmarks/results/vs_cleanrl/: runs.csv (one row per run), vs_cleanrl.md (per algorithm: the IQM over seeds of each
side with its 95 % bootstrap interval, and the difference with its interval) and one figure per algorithm.

    pip install -r benchmarks/requirements-bench.txt -r requirements-mujoco.txt
    python benchmarks/vs_cleanrl.py --cleanrl ~/cleanrl --cleanrl-python ~/cleanrl-venv/bin/python
    python benchmarks/vs_cleanrl.py ... --algorithms td3 --seeds 1 2 3 --sides cleanrl   # a part of it
    python benchmarks/vs_cleanrl.py --sides   # no side: runs nothing, tabulates the finished runs of the seeds
"""

import csv
import os
import sys
import time
from dataclasses import dataclass, field

import numpy as np
import torch
import tyro

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import RESULTS, RUNS, pyplot, run_all, run_script, save_plot, scalars, write_report  # noqa: E402
from learning import bootstrap_ci, iqm, machine, plot_seeds  # noqa: E402

# Runs CleanRL's script (argv[1]) unchanged, as `python SCRIPT ARGS` would, then saves the networks it ends with.
LAUNCHER = """
import runpy, sys, torch
sys.argv = sys.argv[1:]
done = runpy.run_path(sys.argv[0], run_name="__main__")
saved = {name: done[name].state_dict() for name in ("actor", "qf1", "qf2", "q_network") if name in done}
if "log_alpha" in done:
    saved["log_alpha"] = done["log_alpha"].detach()
torch.save(saved, "final_networks.pt")
"""


@dataclass
class Case:
    ours: str  # our script
    cleanrl: str  # CleanRL's script of the same algorithm ("" for none: Double DQN)
    env_id: str
    budget: int
    hp: dict  # given to both sides under the same names
    own: list  # what only our script is told: the same settings under our names
    names: dict  # CleanRL's network -> (our network, {CleanRL's layer prefix: ours})


MLP = {"fc1.": "net.0.", "fc2.": "net.2."}
ACTOR = {**MLP, "fc_mu.": "net.4."}
CRITIC = {**MLP, "fc3.": "net.4."}
SAC_ACTOR = {**MLP, "fc_mean.": "mean.", "fc_logstd.": "log_std."}
# CleanRL's defaults for MuJoCo but the budget and the random warm-up (10k steps instead of 25k, 5k for SAC).
HALF_CHEETAH = dict(
    env_id="HalfCheetah-v4", total_timesteps=100_000, learning_starts=10_000, buffer_size=1_000_000, gamma=0.99,
    tau=0.005, batch_size=256,
)  # fmt: skip
# CleanRL's dqn.py defaults, all of them. Ours anneals its learning rate by default; CleanRL's does not.
CARTPOLE = dict(
    env_id="CartPole-v1", total_timesteps=500_000, learning_rate=2.5e-4, buffer_size=10_000, gamma=0.99, tau=1.0,
    target_network_frequency=500, batch_size=128, start_e=1.0, end_e=0.05, exploration_fraction=0.5,
    learning_starts=10_000, train_frequency=10,
)  # fmt: skip
DQN_NAMES = {"q_network": ("q_network", {"network.": "net."})}
CASES = {
    "ddpg": Case(
        "ddpg.py", "ddpg_continuous_action.py", "HalfCheetah-v4", 100_000,
        dict(HALF_CHEETAH, learning_rate=3e-4, exploration_noise=0.1, policy_frequency=2), [],
        {"actor": ("actor", ACTOR), "qf1": ("qf1", CRITIC)},
    ),
    "td3": Case(
        "td3.py", "td3_continuous_action.py", "HalfCheetah-v4", 100_000,
        dict(HALF_CHEETAH, learning_rate=3e-4, exploration_noise=0.1, policy_frequency=2, policy_noise=0.2,
             noise_clip=0.5), [],
        {"actor": ("actor", ACTOR), "qf1": ("qf1", CRITIC), "qf2": ("qf2", CRITIC)},
    ),
    # CleanRL's SAC makes 2 actor (and temperature) updates every 2nd step, ours one every `policy-frequency` critic
    # updates: policy frequency 1 on our side makes as many actor updates. The temperature is tuned on both sides.
    "sac": Case(
        "sac_continuous.py", "sac_continuous_action.py", "HalfCheetah-v4", 100_000,
        dict(HALF_CHEETAH, policy_lr=3e-4, q_lr=1e-3, target_network_frequency=1),  # alpha tuned from 1 on both sides
        ["--policy-frequency", "1"],
        {"actor": ("actor", SAC_ACTOR), "qf1": ("qf1", CRITIC), "qf2": ("qf2", CRITIC),
         "log_alpha": ("temperature", {})},
    ),
    "dqn": Case("dqn.py", "dqn.py", "CartPole-v1", 500_000, CARTPOLE, ["--no-anneal-lr"], DQN_NAMES),
    "double_dqn": Case("double_dqn.py", "", "CartPole-v1", 500_000, CARTPOLE, ["--no-anneal-lr"], DQN_NAMES),
}  # fmt: skip
CLEANRL_PUBLISHED = {"dqn": "488.69 ± 16.11 (CleanRL's docs, dqn.py on CartPole-v1, 500k steps, 3 seeds)"}


@dataclass
class Args:
    cleanrl: str = os.path.expanduser("~/cleanrl")
    """a directory holding CleanRL's scripts and its cleanrl_utils package"""
    cleanrl_python: str = os.path.expanduser("~/cleanrl-venv/bin/python")
    """the Python of the virtual environment that runs CleanRL's scripts"""
    algorithms: list[str] = field(default_factory=lambda: list(CASES))
    """the comparisons to run: ddpg, td3, sac (HalfCheetah-v4), dqn, double_dqn (CartPole-v1)"""
    sides: list[str] = field(default_factory=lambda: ["ours", "cleanrl"])
    """which side's runs to run now (none: only the report; it uses the finished runs of the algorithms and seeds)"""
    seeds: list[int] = field(default_factory=lambda: [1, 2, 3, 4, 5])
    """the seeds, the same on both sides"""
    jobs: int = 1
    """runs at the same time, one torch thread each"""
    out_dir: str = os.path.join(RESULTS, "vs_cleanrl")
    """where the CSV, the table and the figures go"""


def as_flags(hp: dict) -> list:
    """{"batch_size": 256} -> ["--batch-size", "256"]"""
    return [x for k, v in hp.items() for x in (f"--{k.replace('_', '-')}", str(v))]


def workdir(name: str, side: str, seed: int) -> str:
    return os.path.join(RUNS, f"vs_cleanrl__{name}__{side}__{seed}")


def ours_run(name: str, seed: int) -> dict:
    case = CASES[name]
    every = ["--checkpoint-frequency", str(case.budget // 10)]  # a run cut short goes on from its last checkpoint
    flags = [*as_flags(case.hp), *case.own, "--seed", str(seed), *every]
    return run_script(case.ours, flags, workdir(name, "ours", seed), resumable=True)


def cleanrl_run(args: Args, name: str, seed: int) -> dict:
    """CleanRL's script, unchanged, then its final networks evaluated by our script of the same algorithm."""
    case, folder = CASES[name], workdir(name, "cleanrl", seed)
    script = os.path.join(args.cleanrl, case.cleanrl)
    python = [args.cleanrl_python, "-c", LAUNCHER]
    result = run_script(script, [*as_flags(case.hp), "--seed", str(seed)], folder, python=python,
                        env={"PYTHONPATH": args.cleanrl})  # fmt: skip
    converted = os.path.join(folder, "final_networks_ours.pt")
    if not os.path.exists(converted):
        torch.save(our_names(torch.load(os.path.join(folder, "final_networks.pt")), case.names), converted)
    flags = ["--env-id", case.env_id, "--seed", str(seed), "--load-model", converted, "--total-timesteps", "0"]
    evaluation = run_script(case.ours, flags, os.path.join(folder, "eval"))
    return dict(result, eval=evaluation["eval"])


def our_names(saved: dict, names: dict) -> dict:
    """CleanRL's state dicts under our scripts' names: the same layers, named after our nn.Sequential's positions."""
    ours = {}
    for theirs, (name, prefixes) in names.items():
        if not prefixes:  # log alpha: a one-element tensor on CleanRL's side, a scalar in a ParameterDict on ours
            ours[name] = {"log_alpha": saved[theirs].reshape(())}
            continue
        state = {}
        for key, value in saved[theirs].items():
            prefix = next((p for p in prefixes if key.startswith(p)), "")
            state[prefixes[prefix] + key[len(prefix) :] if prefix else key] = value
        if "action_scale" in state:  # per dimension (CleanRL's DDPG keeps them with a batch dimension of 1), and
            for key in ("action_scale", "action_bias"):  # our actors also keep the bounds themselves
                state[key] = state[key].reshape(-1)
            state["action_low"] = state["action_bias"] - state["action_scale"]
            state["action_high"] = state["action_bias"] + state["action_scale"]
        ours[name] = state
    return ours


def training_returns(logged: dict, marks) -> list:
    """The mean return of the last 10 training episodes finished by each mark."""
    steps, returns = map(np.array, logged["charts/episodic_return"])
    return [float(returns[steps <= mark][-10:].mean()) for mark in marks]


def difference_ci(ours, theirs, samples: int = 2000, seed: int = 0) -> tuple:
    """A 95 % percentile-bootstrap interval of IQM(ours) - IQM(theirs), the seeds of each side resampled apart."""
    ours, theirs, rng = np.asarray(ours, float), np.asarray(theirs, float), np.random.default_rng(seed)
    draws = [iqm(rng.choice(ours, len(ours))) - iqm(rng.choice(theirs, len(theirs))) for _ in range(samples)]
    return float(np.percentile(draws, 2.5)), float(np.percentile(draws, 97.5))


def finished(name: str, side: str, seeds) -> dict:
    """{seed: (result, logged scalars)} of the finished runs of one side."""
    runs = {}
    for seed in seeds:
        folder = workdir(name, side, seed)
        done = os.path.join(folder, "result.json"), os.path.join(folder, "eval", "result.json")
        if os.path.exists(done[0]) and (side == "ours" or os.path.exists(done[1])):
            result = run_script(CASES[name].ours, [], folder)  # reads the cached result
            if side == "cleanrl":
                result = dict(result, eval=run_script(CASES[name].ours, [], os.path.join(folder, "eval"))["eval"])
            runs[seed] = result, scalars(folder, result)
    return runs


def report(args: Args) -> None:
    os.makedirs(args.out_dir, exist_ok=True)
    rows, lines = (
        [],
        [
            f"Measured on {machine()}. Training return: the mean of the last 10 training episodes by the budget's end; "
            "final evaluation: 10 episodes without exploration, our evaluation code on both sides. IQM over seeds, "
            "[95 % bootstrap interval]; the difference is ours − CleanRL's.",
            "",
            "| algorithm | task, budget | measure | ours | CleanRL's | difference | seeds (ours, CleanRL's) |",
            "| --- | --- | --- | --- | --- | --- | --- |",
        ],
    )
    plt = pyplot("figures")
    for name in args.algorithms:
        case = CASES[name]
        marks = [case.budget * k // 5 for k in range(1, 6)]
        sides = {side: finished(name, side, args.seeds) for side in ("ours", "cleanrl") if side != "cleanrl" or
                 case.cleanrl}  # fmt: skip
        for side, runs in sides.items():
            for seed, (result, logged) in runs.items():
                rows.append([name, side, seed, case.env_id, case.budget, *training_returns(logged, marks),
                             result["eval"], result["wall_s"]])  # fmt: skip
        for measure, value in [
            ("training return", lambda run: training_returns(run[1], marks)[-1]),
            ("final evaluation", lambda run: run[0]["eval"]),
        ]:
            values = {side: [value(run) for run in runs.values()] for side, runs in sides.items()}
            cells = []
            for side in ("ours", "cleanrl"):
                v = values.get(side, [])
                cells.append(f"{iqm(v):.1f} [{bootstrap_ci(v)[0]:.1f}, {bootstrap_ci(v)[1]:.1f}]" if v else "—")
            if values.get("ours") and values.get("cleanrl"):
                low, high = difference_ci(values["ours"], values["cleanrl"])
                cells.append(f"{iqm(values['ours']) - iqm(values['cleanrl']):+.1f} [{low:+.1f}, {high:+.1f}]")
            else:
                cells.append("—")
            counts = f"{len(values.get('ours', []))}, {len(values.get('cleanrl', []))}"
            lines.append(f"| {name} | {case.env_id}, {case.budget // 1000}k | {measure} | {' | '.join(cells)} | "
                         f"{counts} |")  # fmt: skip
        if plt is not None and any(sides.values()):
            figure(plt, name, case, sides, args.out_dir)
    published = [f"- {name}: CleanRL publishes {text}" for name, text in CLEANRL_PUBLISHED.items()]
    write_report([*lines, "", *published], os.path.join(args.out_dir, "vs_cleanrl.md"))
    with open(os.path.join(args.out_dir, "runs.csv"), "w", newline="") as f:
        writer = csv.writer(f)
        marks = [f"training_return_{k}_5" for k in range(1, 6)]
        writer.writerow(["algorithm", "side", "seed", "env", "budget", *marks, "final_eval", "wall_s"])
        writer.writerows(rows)


def figure(plt, name: str, case: Case, sides: dict, out_dir: str) -> None:
    """Training return against steps, each side's seeds (and from 5 seeds on their mean with its 95 % interval)."""
    width = case.budget // 20
    edges = np.arange(0, case.budget + 1, width)
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for (side, runs), colour in zip(sides.items(), ("tab:blue", "tab:orange")):
        per_seed = []
        for result, logged in runs.values():
            steps, returns = map(np.array, logged["charts/episodic_return"])
            inside = [(steps > lo) & (steps <= hi) for lo, hi in zip(edges[:-1], edges[1:])]
            per_seed.append([returns[m].mean() if m.any() else np.nan for m in inside])
        plot_seeds(ax, edges[1:], per_seed, list(runs), colour, "ours: " if side == "ours" else "CleanRL's: ")
    ax.xaxis.set_major_formatter(lambda value, _: f"{value / 1000:g}k")
    ax.set_xlabel("environment steps")
    ax.set_ylabel(f"training return (mean per {width // 1000}k steps)")
    theirs = f" and CleanRL's {case.cleanrl}" if case.cleanrl else ""
    ax.set_title(f"{case.ours}{theirs} on {case.env_id}", fontsize=10)
    ax.legend(fontsize=7)
    save_plot(fig, os.path.join(out_dir, f"{name}.png"))
    plt.close(fig)


def main() -> None:
    args = tyro.cli(Args)
    unknown = [a for a in args.algorithms if a not in CASES] + [s for s in args.sides if s not in ("ours", "cleanrl")]
    if unknown or args.jobs < 1 or not args.seeds:
        print(f"error: unknown --algorithms or --sides {unknown}, or --jobs < 1, or no --seeds", file=sys.stderr)
        sys.exit(2)
    args.cleanrl = os.path.abspath(os.path.expanduser(args.cleanrl))
    if "cleanrl" in args.sides and not os.path.isfile(args.cleanrl_python):
        print(f"error: --cleanrl-python {args.cleanrl_python} is not an interpreter", file=sys.stderr)
        sys.exit(2)
    jobs = [(name, side, seed) for seed in args.seeds for name in args.algorithms for side in args.sides
            if side == "ours" or CASES[name].cleanrl]  # fmt: skip
    start, done = time.time(), []

    def one(job):
        name, side, seed = job
        result = ours_run(name, seed) if side == "ours" else cleanrl_run(args, name, seed)
        done.append(job)
        print(f"[{len(done)}/{len(jobs)}, {time.time() - start:.0f} s] {name} {side} seed {seed}: "
              f"eval {result['eval']}, {result['wall_s']:.0f} s", flush=True)  # fmt: skip

    print(f"{len(jobs)} runs, {args.jobs} at a time; finished runs under {RUNS} are reused", flush=True)
    run_all(one, jobs, args.jobs)
    report(args)


if __name__ == "__main__":
    main()
