"""The numeric pin (`workers.numerics`): which host settings move the bits, and what the pin costs.

Each row trains one seeded PPO on BipedalWalker-v3 (`workers.training.train`, the quick preset's
hyperparameters) in a fresh subprocess under some host settings, and prints the hash of the
parameters it gives (`workers.model_bytes.parameters_hash`) and its steps per second. Rows with
``MINSUB_NUMERICS=native`` show what the libraries choose on their own; the others run under the
project's pin, whatever the host preset. The cost rows alternate pinned and native runs so that
drifts in machine load hit both alike.

    python bench/bench_numerics.py --timesteps 4096 --repeats 3
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = """
import json, sys, time
import workers  # the pin, before torch loads
from workers import numerics
from workers.model_bytes import parameters_hash
from workers.training import TrainSpec, train
t0 = time.process_time()
out = train(TrainSpec("BipedalWalker-v3", {}, seed=0, timesteps=int(sys.argv[1])))
seconds = time.process_time() - t0
rate = out.timesteps / seconds
print(json.dumps({"hash": parameters_hash(out.model), "steps_per_cpu_second": rate,
                  "path": numerics.path()}))
"""

NATIVE = {"MINSUB_NUMERICS": "native"}
SETTINGS: dict[str, dict[str, str]] = {
    "native": NATIVE,
    "native, MKL_CBWR=AVX2": NATIVE | {"MKL_CBWR": "AVX2"},
    "native, MKL_CBWR=AVX512": NATIVE | {"MKL_CBWR": "AVX512"},
    "native, MKL_CBWR=COMPATIBLE": NATIVE | {"MKL_CBWR": "COMPATIBLE"},
    "native, ATEN_CPU_CAPABILITY=avx2": NATIVE | {"ATEN_CPU_CAPABILITY": "avx2"},
    "native, ATEN_CPU_CAPABILITY=default": NATIVE | {"ATEN_CPU_CAPABILITY": "default"},
    "native, ONEDNN_MAX_CPU_ISA=AVX2": NATIVE | {"ONEDNN_MAX_CPU_ISA": "AVX2"},
    "native, MKL_CBWR=AVX2 ATEN_CPU_CAPABILITY=avx2": NATIVE
    | {"MKL_CBWR": "AVX2", "ATEN_CPU_CAPABILITY": "avx2"},
    "pinned": {},
    "pinned, host MKL_CBWR=AVX512": {"MKL_CBWR": "AVX512"},
    "pinned, host MKL_CBWR=COMPATIBLE": {"MKL_CBWR": "COMPATIBLE"},
    "pinned, host ATEN_CPU_CAPABILITY=default": {"ATEN_CPU_CAPABILITY": "default"},
}
"""Row label -> the variables set in the child's environment (on top of a clean one)."""
CLEARED = ("MKL_CBWR", "ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA", "MINSUB_NUMERICS")


def child(timesteps: int, settings: dict[str, str]) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in CLEARED} | settings
    out = subprocess.run(
        [sys.executable, "-c", CHILD, str(timesteps)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=4096)
    parser.add_argument("--repeats", type=int, default=3, help="pinned/native pairs for the cost")
    parser.add_argument("--cost-only", action="store_true", help="skip the table of bits")
    args = parser.parse_args()

    if not args.cost_only:
        bits(args.timesteps)
    cost(args.timesteps, args.repeats)


def bits(timesteps: int) -> None:
    print(f"## Bits: one {timesteps}-step PPO per row")
    print("| settings | parameters hash | CPU capability | steps per CPU-second |")
    print("|---|---|---|---|")
    for label, settings in SETTINGS.items():
        got = child(timesteps, settings)
        print(
            f"| {label} | `{got['hash'][:12]}` | {got['path']['cpu_capability']} | "
            f"{got['steps_per_cpu_second']:.0f} |"
        )


def cost(timesteps: int, repeats: int) -> None:
    rates: dict[str, list[float]] = {"pinned": [], "native": []}
    for _ in range(repeats):
        for label in rates:
            rates[label].append(child(timesteps, SETTINGS[label])["steps_per_cpu_second"])
    pinned, native = (statistics.median(rates[k]) for k in ("pinned", "native"))
    print(f"\n## Cost: {repeats} alternating pairs of {timesteps} steps")
    print("medians of steps per CPU-second:")
    print(f"pinned {pinned:.0f}, native {native:.0f}, pinned / native {pinned / native:.3f}")
    for label, runs in rates.items():
        print(f"{label}: {[round(r) for r in runs]}")


if __name__ == "__main__":
    main()
