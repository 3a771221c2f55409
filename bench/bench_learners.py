"""Training speed of each learner on BipedalWalker-v3 at its default settings (rl-baselines3-zoo's,
`workers.hyperparams`): env steps per CPU-second of `workers.training.train`, one torch thread.

Each learner trains in a fresh subprocess for `--steps` env steps past its warm-up (PPO: whole
rollouts of n_envs x n_steps, 65,536 at the zoo's settings), timed from the first progress report
at or past the warm-up to the end: the steady rate a long run sees. The warm-up is where the rate
is not yet the steady one: TD3's and SAC's `learning_starts` (random actions, no gradient step)
plus one report interval; PPO's first rollout and update; rounded up to a progress report. The
learners alternate over `--repeats` rounds, so that drifts in machine load hit each alike;
reported are each run's rate and the medians.

    python bench/bench_learners.py --steps 4096 --repeats 3
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import workers  # noqa: E402, F401  (the numeric pin, before torch loads)
from workers.learners import BY_NAME  # noqa: E402

ENV_ID = "BipedalWalker-v3"
LEARNERS = tuple(BY_NAME)


def warm_up(algo: str) -> int:
    """Env steps before the steady rate: see the module docstring."""
    from workers.hyperparams import resolve
    from workers.training import PROGRESS_EVERY

    hp = resolve(algo, ENV_ID, {})
    if algo == "ppo":
        steps = int(hp["n_envs"]) * int(hp["n_steps"])
    else:
        steps = int(hp["learning_starts"]) + PROGRESS_EVERY
    # On a report: the progress callback reports at multiples of PROGRESS_EVERY.
    return -(-steps // PROGRESS_EVERY) * PROGRESS_EVERY


def whole(algo: str, steps: int) -> int:
    """`steps` rounded up to whole rollouts: PPO collects n_envs x n_steps and then updates, and
    its progress stops at the budget while the rollout goes on."""
    from workers.hyperparams import resolve

    hp = resolve(algo, ENV_ID, {})
    unit = int(hp["n_envs"]) * int(hp["n_steps"]) if algo == "ppo" else 1
    return -(-steps // unit) * unit


def run_one(algo: str, steps: int, seed: int) -> dict[str, float]:
    """One training of `algo`: the steps and CPU seconds from the warm-up to the end."""
    from workers.specs import TrainSpec
    from workers.training import train

    start, steps = warm_up(algo), whole(algo, steps)
    marks: list[tuple[int, float]] = []

    def progress(done: int, total: int) -> None:
        if done >= start and (not marks or done > marks[-1][0]):
            marks.append((done, time.process_time()))

    spec = TrainSpec(ENV_ID, {}, seed=seed, timesteps=start + steps, algo=algo)
    train(spec, progress=progress)
    (first, c0), (last, c1) = marks[0], marks[-1]
    return {"steps": last - first, "cpu": c1 - c0, "from": first}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--steps", type=int, default=4096, help="env steps timed, past the warm-up")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--learners", nargs="+", choices=LEARNERS, default=list(LEARNERS))
    p.add_argument("--one", choices=LEARNERS, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.one:
        print(json.dumps(run_one(args.one, args.steps, args.seed)))
        return
    rates: dict[str, list[float]] = {algo: [] for algo in args.learners}
    for i in range(args.repeats):
        for algo in args.learners:
            cmd = [sys.executable, __file__, "--one", algo, "--steps", str(args.steps)]
            out = subprocess.run(
                [*cmd, "--seed", str(args.seed)], check=True, capture_output=True, text=True
            ).stdout
            r = json.loads(out.strip().splitlines()[-1])
            rates[algo].append(r["steps"] / r["cpu"])
            print(
                f"repeat {i} {algo}: {r['steps']} steps from step {r['from']} in "
                f"{r['cpu']:.1f} CPU s: {rates[algo][-1]:.0f} steps/s",
                flush=True,
            )
    cmd = "python bench/bench_learners.py " + " ".join(sys.argv[1:])
    print(f"\n| learner | {' | '.join(f'run {i + 1}' for i in range(args.repeats))} | median |")
    print("|---" * (args.repeats + 2) + "|")
    for algo, xs in rates.items():
        cells = " | ".join(f"{x:.0f}" for x in xs)
        print(f"| {algo} | {cells} | {statistics.median(xs):.0f} |")
    print(f"\nenv steps per CPU-second ({platform.machine()}, `{cmd}`)")


if __name__ == "__main__":
    main()
