"""Models out: a model artifact (`workers.model_bytes`) as the files the SB3 ecosystem reads.

Two layouts (`minsub-orch export MODEL_ID -o DIR --format sb3|zoo`):

- `sb3` (`export_sb3`): `DIR/model.zip`, the model exactly as SB3's `model.save` writes it (load
  it with plain `PPO.load("DIR/model.zip")`); `DIR/vecnormalize.pkl`, a pickled `VecNormalize`
  as SB3 and rl-baselines3-zoo save it (`VecNormalize.load("DIR/vecnormalize.pkl", venv)`), only
  when the model was trained with normalisation; `DIR/meta.json`, what the model is (algo,
  env_id, reward weights, timesteps, seed, hyperparameters: the artifact's metadata).
- `zoo` (`export_zoo`): rl-baselines3-zoo's experiment layout, so that `python -m rl_zoo3.enjoy
  --algo ALGO --env ENV_ID -f DIR --exp-id 1` (and `record_video`, the hub tools) run it:

      DIR/<algo>/<name>_1/<name>.zip              the SB3 model
      DIR/<algo>/<name>_1/<name>/vecnormalize.pkl (when normalised)
      DIR/<algo>/<name>_1/<name>/config.yml       hyperparameters, as the zoo's own
      DIR/<algo>/<name>_1/<name>/args.yml         the zoo's command-line arguments
      DIR/<algo>/<name>_1/<name>/meta.json        the artifact's metadata

  `<name>` is the env id as the zoo names folders (`zoo_env_name`: "/" becomes "-", so
  `minsub/CursorPointing-v0` is `minsub-CursorPointing-v0`). The zoo's `enjoy` reads `config.yml`
  (`normalize` decides whether it loads `vecnormalize.pkl`), `args.yml` (`env_kwargs`) and the
  zip. Our hyperparameters already follow the zoo's names (`workers.hyperparams`), so
  `config.yml` is the model's resolved hyperparameters plus `n_timesteps`.

An existing export of the same name in `DIR` is replaced.

The pickle is built the way the zoo builds its own: a `VecNormalize` over a one-env
`DummyVecEnv` of the model's env, the stored statistics (`NormStats`) copied in, then set for
evaluation (`training = False`, `norm_reward = False`) and saved with `VecNormalize.save`.

Security: `vecnormalize.pkl` (and the SB3 zip's pickled entries) are unpickled by whoever loads
them, and unpickling runs code: load exported files only from a source you trust. Exporting
itself reads the artifact's JSON and zip entries; it never unpickles the model.
"""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from workers.envs import make
from workers.model_bytes import NormStats, read_meta, read_norm

FORMATS = ("sb3", "zoo")
"""The export layouts, for `minsub-orch export --format`."""
ZOO_EXPERIMENT_ID = 1
"""The zoo experiment id an export is written as (`DIR/<algo>/<name>_1`)."""

_SB3_ENTRY = "sb3.zip"


@dataclass(frozen=True)
class Exported:
    """What an export wrote: the SB3 zip, the VecNormalize pickle (None: not normalised), the
    folder of the layout (the zoo's experiment folder, or DIR) and every file written; the
    model's algorithm and env id."""

    algo: str
    env_id: str
    model: Path
    vecnormalize: Path | None
    folder: Path
    files: tuple[Path, ...]


def zoo_env_name(env_id: str) -> str:
    """The env id as rl-baselines3-zoo names its folders and files (its `EnvironmentName`):
    slashes become dashes, and of `module:EnvId` only `EnvId` is kept."""
    name = env_id.replace("/", "-")
    if ":" in name:
        parts = name.split(":")
        if len(parts) != 2:
            raise ValueError(f"env id {env_id!r} has more than one colon")
        name = parts[1]
    return name


def sb3_zip(data: bytes) -> bytes:
    """The SB3 zip inside an artifact, as `model.save` wrote it (no unpickling)."""
    read_meta(data)  # a clear ValueError for bytes that are not an artifact
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        return zf.read(_SB3_ENTRY)


def vecnormalize_for(env_id: str, norm: NormStats) -> VecNormalize:
    """A `VecNormalize` over one `env_id` env holding `norm`'s statistics, set for evaluation
    (`training = False`, `norm_reward = False`), as the zoo loads one for `enjoy`."""
    venv = DummyVecEnv([lambda: make(env_id)])
    vecnorm = VecNormalize(
        venv,
        training=False,
        norm_obs=norm.norm_obs,
        norm_reward=norm.norm_reward,
        clip_obs=norm.clip_obs,
        clip_reward=norm.clip_reward,
        gamma=norm.gamma,
        epsilon=norm.epsilon,
    )
    norm.apply_to(vecnorm)
    vecnorm.norm_reward = False
    return vecnorm


def _write_vecnormalize(env_id: str, norm: NormStats, path: Path) -> Path:
    vecnorm = vecnormalize_for(env_id, norm)
    try:
        vecnorm.save(str(path))
    finally:
        vecnorm.close()
    return path


def _write_common(data: bytes, model_path: Path, params: Path) -> tuple[Path, Path | None, Path]:
    """The zip at `model_path`; `vecnormalize.pkl` and `meta.json` in `params`."""
    meta = read_meta(data)
    norm = read_norm(data)
    params.mkdir(parents=True, exist_ok=True)
    model_path.parent.mkdir(parents=True, exist_ok=True)
    model_path.write_bytes(sb3_zip(data))
    pkl = None
    if norm is not None:
        pkl = _write_vecnormalize(meta["env_id"], norm, params / "vecnormalize.pkl")
    meta_path = params / "meta.json"
    meta_path.write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    return model_path, pkl, meta_path


def export_sb3(data: bytes, folder: str | Path) -> Exported:
    """Write `folder/model.zip`, `folder/vecnormalize.pkl` (when normalised) and
    `folder/meta.json` (the module docstring)."""
    out = Path(folder)
    meta = read_meta(data)
    model, pkl, meta_path = _write_common(data, out / "model.zip", out)
    files = tuple(p for p in (model, pkl, meta_path) if p is not None)
    return Exported(meta["algo"], meta["env_id"], model, pkl, out, files)


def zoo_config(meta: Mapping[str, Any], *, normalised: bool) -> dict[str, Any]:
    """The zoo's `config.yml` of a model: its hyperparameters (zoo names), `n_timesteps`, and
    `normalize` false when the model has no statistics (so `enjoy` loads no pickle)."""
    config: dict[str, Any] = dict(meta.get("hyperparams") or {})
    config["n_timesteps"] = int(meta["timesteps"])
    if not normalised:
        config["normalize"] = False
    elif not config.get("normalize"):
        config["normalize"] = True
    return config


def zoo_args(meta: Mapping[str, Any]) -> dict[str, Any]:
    """The zoo's `args.yml` of a model: the training command's arguments the zoo's tools read
    (`env_kwargs` above all: none, our envs are built with their registered defaults)."""
    return {
        "algo": meta["algo"],
        "env": meta["env_id"],
        "env_kwargs": None,
        "hyperparams": None,
        "n_timesteps": int(meta["timesteps"]),
        "seed": meta.get("seed"),
        "reward_weights": dict(meta.get("weights") or {}),
        "trained_by": "minsub-orch",
    }


def export_zoo(data: bytes, folder: str | Path) -> Exported:
    """Write rl-baselines3-zoo's experiment layout of the model under `folder` (the module
    docstring); returns the experiment folder `folder/<algo>/<name>_1` and the files."""
    meta = read_meta(data)
    name = zoo_env_name(meta["env_id"])
    experiment = Path(folder) / meta["algo"] / f"{name}_{ZOO_EXPERIMENT_ID}"
    params = experiment / name
    model, pkl, meta_path = _write_common(data, experiment / f"{name}.zip", params)
    config = params / "config.yml"
    config.write_text(yaml.safe_dump(zoo_config(meta, normalised=pkl is not None)))
    args = params / "args.yml"
    args.write_text(yaml.safe_dump(zoo_args(meta)))
    files = tuple(p for p in (model, pkl, config, args, meta_path) if p is not None)
    return Exported(meta["algo"], meta["env_id"], model, pkl, experiment, files)


def check_format(fmt: str) -> str:
    """`fmt` if it is one of `FORMATS`, else `ValueError`."""
    if fmt not in FORMATS:
        raise ValueError(f"--format must be one of {', '.join(FORMATS)}, not {fmt!r}")
    return fmt


def export_model(data: bytes, folder: str | Path, fmt: str = "zoo") -> Exported:
    """Export an artifact in layout `fmt` ("sb3" or "zoo") under `folder`."""
    if check_format(fmt) == "sb3":
        return export_sb3(data, folder)
    return export_zoo(data, folder)
