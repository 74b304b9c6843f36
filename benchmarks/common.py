"""What the benchmarks share: run a script as a user would (resumably), and read back what it logged."""

import glob
import json
import os
import subprocess
import sys
import time

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run_script(script: str, args: list, workdir: str) -> dict:
    """`python SCRIPT ARGS` in workdir, unless a finished run is already there; returns its result.

    The result ({"eval": final mean return or None, "wall_s": seconds, "run_dir": the TensorBoard directory})
    is written to workdir/result.json only when the run exits 0, so a run cut short by Ctrl-C or a crash is
    simply run again next time, and a finished one is never repeated.
    """
    result_path = os.path.join(workdir, "result.json")
    if os.path.exists(result_path):
        with open(result_path) as f:
            return json.load(f)
    os.makedirs(workdir, exist_ok=True)
    for old in glob.glob(os.path.join(workdir, "runs", "*")):  # the remains of an unfinished attempt
        for path in glob.glob(os.path.join(old, "*")):
            os.remove(path)
        os.rmdir(old)
    start = time.time()
    with open(os.path.join(workdir, "stdout.txt"), "w") as out, open(os.path.join(workdir, "stderr.txt"), "w") as err:
        proc = subprocess.run([sys.executable, os.path.join(ROOT, script), *args], cwd=workdir, stdout=out, stderr=err)
    if proc.returncode == 130:
        raise KeyboardInterrupt
    if proc.returncode != 0:
        raise RuntimeError(f"{script} {' '.join(args)} failed (exit {proc.returncode}): see {workdir}/stderr.txt")
    with open(os.path.join(workdir, "stdout.txt")) as f:
        evals = [line for line in f.read().splitlines() if line.startswith("eval: mean_return=")]
    (run_dir,) = glob.glob(os.path.join(workdir, "runs", "*"))
    result = {
        "eval": float(evals[-1].split("mean_return=")[1].split()[0]) if evals else None,
        "wall_s": round(time.time() - start, 1),
        "run_dir": os.path.relpath(run_dir, workdir),
    }
    with open(result_path + ".tmp", "w") as f:
        json.dump(result, f)
    os.replace(result_path + ".tmp", result_path)
    return result


def scalars(workdir: str, result: dict) -> dict:
    """{tag: ([steps], [values])} of a finished run."""
    acc = EventAccumulator(os.path.join(workdir, result["run_dir"]), size_guidance={"scalars": 0})
    acc.Reload()
    return {
        tag: ([e.step for e in acc.Scalars(tag)], [e.value for e in acc.Scalars(tag)]) for tag in acc.Tags()["scalars"]
    }
