"""Training throughput: `workers.training.train` against a plain stable-baselines3 script.

Both train PPO on BipedalWalker-v3 with the same hyperparameters (rl-baselines3-zoo's, from
`workers.hyperparams`) and the same number of envs (a DummyVecEnv, VecNormalize), torch on one
thread, on CPU. The plain script uses `gymnasium.make` directly; `train` goes through
`workers.envs.make` (reward components), `WeightedReward`, the progress callback, and writes and
hashes the model artifact. Each run is a fresh subprocess; the two kinds alternate (plain, train,
plain, train, ...) so that drifts in machine load hit both alike. Reported: steps per second of
each run (wall time of build + learn + save), medians, and the ratio of the medians.

    python bench/bench_train.py --timesteps 65536 --repeats 5 --png docs/img/bench_train.png
"""

from __future__ import annotations

import argparse
import io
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

ENV_ID = "BipedalWalker-v3"
KINDS = {"plain": "plain SB3 script", "train": "`workers.training.train`"}


def run_plain(timesteps: int, seed: int) -> tuple[int, float, float]:
    """A plain SB3 script: (timesteps done, wall and CPU seconds of build + learn + save)."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from workers.hyperparams import normalize_kwargs, resolve, sb3_kwargs

    torch.set_num_threads(1)
    hp = resolve("ppo", ENV_ID, {})
    t0, c0 = time.perf_counter(), time.process_time()
    venv = make_vec_env(ENV_ID, n_envs=hp["n_envs"], seed=seed, vec_env_cls=DummyVecEnv)
    venv = VecNormalize(venv, **(normalize_kwargs(hp) or {}))
    model = PPO(env=venv, seed=seed, device="cpu", verbose=0, **sb3_kwargs(hp, 4))
    model.learn(timesteps)
    model.save(io.BytesIO())
    return model.num_timesteps, time.perf_counter() - t0, time.process_time() - c0


def run_train(timesteps: int, seed: int) -> tuple[int, float, float]:
    """The same through `workers.training.train` (with a progress hook, as the coordinator)."""
    from workers.training import TrainSpec, train

    spec = TrainSpec(ENV_ID, {}, seed=seed, timesteps=timesteps)
    t0, c0 = time.perf_counter(), time.process_time()
    out = train(spec, progress=lambda done, total: None)
    return out.timesteps, time.perf_counter() - t0, time.process_time() - c0


def _figure(runs: dict[str, dict[str, list[float]]], title: str, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(8, 3.2))
    for ax, metric in zip(axes, ("wall", "cpu"), strict=True):
        for j, kind in enumerate(("plain", "train")):
            xs = runs[kind][metric]
            med = statistics.median(xs)
            ax.scatter([j] * len(xs), xs, alpha=0.6)
            ax.hlines(med, j - 0.2, j + 0.2, color="k")
            ax.annotate(f"{med:.0f}", (j + 0.22, med), va="center")
        ax.set_xticks([0, 1], ["plain SB3", "train()"])
        ax.set_xlim(-0.5, 1.7)
        ax.set_ylabel(f"timesteps per {metric} second")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--timesteps", type=int, default=65536)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--png", default=None, help="write a figure of the runs here")
    p.add_argument("--one", choices=["plain", "train"], help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.one:
        fn = run_plain if args.one == "plain" else run_train
        steps, wall, cpu = fn(args.timesteps, args.seed)
        print(json.dumps({"steps": steps, "wall": wall, "cpu": cpu}))
        return
    # steps per second, by kind and by clock (wall; CPU time of the process)
    runs: dict[str, dict[str, list[float]]] = {k: {"wall": [], "cpu": []} for k in KINDS}
    for i in range(args.repeats):
        for kind in KINDS:
            cmd = [sys.executable, __file__, "--one", kind]
            cmd += ["--timesteps", str(args.timesteps), "--seed", str(args.seed)]
            out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
            r = json.loads(out.strip().splitlines()[-1])
            for metric in ("wall", "cpu"):
                runs[kind][metric].append(r["steps"] / r[metric])
            print(
                f"repeat {i} {kind}: {r['steps']} steps, wall {r['wall']:.1f} s, "
                f"cpu {r['cpu']:.1f} s",
                flush=True,
            )
    med = {k: {m: statistics.median(v) for m, v in runs[k].items()} for k in KINDS}
    ratio = {m: med["train"][m] / med["plain"][m] for m in ("wall", "cpu")}
    print(json.dumps({"steps_per_second": runs, "median": med, "ratio": ratio}))
    cmd = "python bench/bench_train.py " + " ".join(sys.argv[1:])
    print()
    print("| steps/s | " + " | ".join(f"run {i + 1}" for i in range(args.repeats)) + " | median |")
    print("|---" * (args.repeats + 2) + "|")
    for kind in KINDS:
        for metric in ("wall", "cpu"):
            cells = " | ".join(f"{x:.0f}" for x in runs[kind][metric])
            print(f"| {KINDS[kind]}, {metric} clock | {cells} | {med[kind][metric]:.0f} |")
    print(
        f"\nratio of medians train/plain: wall {ratio['wall']:.3f}, cpu {ratio['cpu']:.3f} "
        f"({platform.machine()}, `{cmd}`)"
    )
    if args.png:
        title = (
            f"PPO BipedalWalker-v3 (zoo settings), {args.repeats} runs each; "
            f"train/plain: wall {ratio['wall']:.3f}, cpu {ratio['cpu']:.3f}"
        )
        _figure(runs, title, args.png)


if __name__ == "__main__":
    main()
