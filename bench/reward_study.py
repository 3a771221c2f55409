"""The proposal's reward-function study (its Figures 3 to 5) on BipedalWalker-v3.

PPO (rl-baselines3-zoo hyperparameters, `workers.hyperparams`) trained under three reward
weightings at one equal budget, each evaluated on the same evaluation seeds:

- `default`: all weights 1 (the env's own reward);
- `torque_inverted`: torque weight -1 (the "inverted motor" walker, rewarded for spending energy);
- `fall_zero`: fall weight 0 (falling costs nothing).

Writes docs/REWARD_STUDY.md (measured numbers only), a GIF per walker under docs/img/, and the
raw results (models and episodes) under --out, from which `--report-only` rewrites the doc.

    python bench/reward_study.py                      # zoo settings, ~300k steps each
    python bench/reward_study.py --tag fast --hyperparams '{"n_envs": 16, "n_steps": 256}'
    python bench/reward_study.py --report-only        # rewrite the doc from --out

Each configuration (`--tag`) keeps its results in --out/TAG/; the doc has a section per tag.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import statistics
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from workers.envs import adapter_for  # noqa: E402
from workers.render import render_frames, write_gif  # noqa: E402
from workers.training import JobSpec, TrainSpec, run_job  # noqa: E402

ENV_ID = "BipedalWalker-v3"
VARIANTS: dict[str, dict[str, float]] = {
    "default": {},
    "torque_inverted": {"torque": -1.0},
    "fall_zero": {"fall": 0.0},
}
CAPTIONS = {
    "default": "all weights 1 (the env's own reward)",
    "torque_inverted": "torque weight -1 (energy use rewarded)",
    "fall_zero": "fall weight 0 (falling is free)",
}


def _fmt(xs: list[float], digits: int = 1) -> str:
    mean = statistics.fmean(xs)
    sd = statistics.pstdev(xs) if len(xs) > 1 else 0.0
    return f"{mean + 0.0:.{digits}f} ± {sd:.{digits}f}"


def run_variant(name: str, args: argparse.Namespace, command: str) -> dict[str, Any]:
    seeds = tuple(range(args.eval_seed0, args.eval_seed0 + args.eval_episodes))
    spec = JobSpec(
        train=TrainSpec(
            ENV_ID,
            VARIANTS[name],
            seed=args.seed,
            timesteps=args.timesteps,
            hyperparams=json.loads(args.hyperparams),
        ),
        eval_seeds=seeds,
    )
    last = [0.0]

    def progress(done: int, total: int) -> None:
        now = time.time()
        if now - last[0] > 30 or done == total:
            last[0] = now
            print(f"[{name}] {done}/{total}", flush=True)

    result = run_job(spec, progress=progress)
    out = Path(args.out) / args.tag
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.minsub").write_bytes(result.model)
    record = {
        "name": name,
        "command": command,
        "weights": VARIANTS[name],
        "seed": args.seed,
        "timesteps": result.timesteps,
        "train_seconds": result.train_seconds,
        "eval_seconds": result.eval_seconds,
        "model_hash": result.model_hash,
        "hyperparams": spec.train.resolved_hyperparams(),
        "episodes": [dataclasses.asdict(e) for e in result.episodes],
    }
    (out / f"{name}.json").write_text(json.dumps(record, indent=1))
    print(
        f"[{name}] trained {result.timesteps} steps in {result.train_seconds:.0f} s, "
        f"mean return {statistics.fmean(e.env_return for e in result.episodes):.1f}",
        flush=True,
    )
    frames = render_frames(result.model, ENV_ID, seeds[0])
    gif = write_gif(frames, _gif_path(args, args.tag, name), every=4, scale=2)
    print(f"[{name}] wrote {gif} ({gif.stat().st_size // 1024} KiB)", flush=True)
    return record


def _gif_path(args: argparse.Namespace, tag: str, name: str) -> Path:
    return Path(args.img) / f"reward_study_{tag}_{name}.gif"


def _section(args: argparse.Namespace, tag: str, records: list[dict[str, Any]]) -> list[str]:
    comps = adapter_for(ENV_ID).components
    r0 = records[0]
    seeds = [e["seed"] for e in r0["episodes"]]
    hp = json.dumps(r0["hyperparams"], sort_keys=True)
    rollout = r0["hyperparams"]["n_envs"] * r0["hyperparams"]["n_steps"]
    lines = [
        f"## Configuration `{tag}`",
        "",
        f"- Command: `{r0['command']}`",
        f"- Training seed {r0['seed']}, {r0['timesteps']} timesteps each (PPO rounds the budget up"
        f" to whole rollouts); PPO hyperparameters: `{hp}`.",
        f"- Evaluation seeds: {seeds[0]}..{seeds[-1]} ({len(seeds)} episodes per walker).",
        f"- PPO updates in this budget: {r0['timesteps'] // rollout} (rollouts of {rollout} steps:"
        f" {r0['hyperparams']['n_envs']} envs × {r0['hyperparams']['n_steps']} steps).",
        "",
        "| walker | weights | "
        + " | ".join(f"{c} cost" for c in comps)
        + " | torque per step | env return | length | outcomes | train time |",
        "|---" * (len(comps) + 7) + "|",
    ]
    for r in records:
        eps = r["episodes"]
        outcomes = Counter(e["outcome"] for e in eps)
        lines.append(
            f"| {r['name']} | {json.dumps(r['weights']) if r['weights'] else 'all 1'} | "
            + " | ".join(_fmt([e["costs"][c] for e in eps]) for c in comps)
            + f" | {_fmt([e['costs']['torque'] / e['length'] for e in eps], 3)}"
            + f" | {_fmt([e['env_return'] for e in eps])}"
            + f" | {_fmt([float(e['length']) for e in eps])}"
            + " | "
            + ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items()))
            + f" | {r['train_seconds']:.0f} s |"
        )
    lines += ["", "Per-episode env return (seed: return):", ""]
    for r in records:
        per = ", ".join(f"{e['seed']}: {e['env_return']:.1f}" for e in r["episodes"])
        lines.append(f"- {r['name']}: {per}")
    lines.append("")
    for r in records:
        gif = _gif_path(args, tag, r["name"])
        if gif.exists():
            rel = Path(os.path.relpath(gif.resolve(), Path(args.doc).resolve().parent))
            lines += [
                f"`{r['name']}`: {CAPTIONS[r['name']]} (evaluation seed {seeds[0]}).",
                "",
                f"![{tag} {r['name']}]({rel.as_posix()})",
                "",
            ]
    incomplete = [n for n in VARIANTS if n not in {r["name"] for r in records}]
    if incomplete:
        lines += [f"Not finished yet: {', '.join(incomplete)}.", ""]
    lines += [
        "Model hashes: "
        + ", ".join(f"{r['name']} `{r['model_hash'][:16]}`" for r in records)
        + f". Raw results: `{Path(args.out) / tag}`.",
        "",
    ]
    return lines


def write_report(args: argparse.Namespace) -> Path:
    root = Path(args.out)
    found_tags = [p.name for p in root.iterdir() if p.is_dir()] if root.is_dir() else []
    tags = sorted(found_tags, key=lambda t: (t != "zoo", t))  # the zoo's settings first
    lines = [
        "# Reward-function study (BipedalWalker-v3)",
        "",
        "The proposal's Figures 3 to 5: PPO trained under three reward weightings at an equal",
        "budget, each evaluated with deterministic actions on the same evaluation seeds (common",
        "random numbers: the same terrains for every walker). Costs are `c_k = -sum_t r_k,t`",
        "(ALGORITHM.md section 1; lower is better), raw (not padded to the horizon); the return is",
        "the env's own (all weights 1), whatever the walker was trained on. Mean ± standard",
        "deviation over the evaluation episodes. Every number below was measured by",
        '`bench/reward_study.py` and written by it; nothing is copied from elsewhere. "Torque per',
        'step" is the torque cost divided by the episode length: walkers that fall early spend',
        "less torque in all, so the raw sum alone understates their rate.",
        f"Machine: {platform.machine()}, Python {platform.python_version()}, one torch thread per",
        "training, trainings one after another (on a shared 2-core machine: train times are wall",
        "times under load).",
        "",
    ]
    found = False
    for tag in tags:
        records = [
            json.loads((root / tag / f"{n}.json").read_text())
            for n in VARIANTS
            if (root / tag / f"{n}.json").exists()
        ]
        if records:
            found = True
            lines += _section(args, tag, records)
    if not found:
        lines += ["No results yet: the study has not finished a variant.", ""]
    path = Path(args.doc)
    path.write_text("\n".join(lines))
    return path


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--timesteps", type=int, default=300_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--eval-seed0", type=int, default=1000)
    p.add_argument("--hyperparams", default="{}", help="JSON overrides (default: zoo values)")
    p.add_argument("--variants", default=",".join(VARIANTS))
    p.add_argument("--tag", default="zoo", help="name of this configuration (a results folder)")
    p.add_argument("--out", default="/tmp/minsub_reward_study")
    p.add_argument("--img", default=str(ROOT / "docs" / "img"))
    p.add_argument("--doc", default=str(ROOT / "docs" / "REWARD_STUDY.md"))
    p.add_argument("--report-only", action="store_true")
    args = p.parse_args()
    command = "python bench/reward_study.py " + " ".join(
        a for a in sys.argv[1:] if a != "--report-only"
    )
    if not args.report_only:
        for name in args.variants.split(","):
            t0 = time.time()
            run_variant(name, args, command.strip())
            print(f"[{name}] done in {time.time() - t0:.0f} s", flush=True)
            write_report(args)
    print(f"wrote {write_report(args)}", flush=True)


if __name__ == "__main__":
    main()
