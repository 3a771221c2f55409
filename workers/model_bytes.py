"""Models as bytes: the SB3 zip, the observation-normalisation statistics and metadata in one
artifact, with a content hash.

Security: loading a model (`load_model`) unpickles. stable-baselines3 stores part of a model
(spaces, schedules) with cloudpickle, and unpickling runs whatever code the bytes name. Only load
artifacts that this system wrote (the coordinator's storage folder, a checkpoint folder of your
own); never load a model file from an untrusted source. `read_meta`, `read_parameters` and
`model_hash` do not unpickle: they read JSON and `torch.load(weights_only=True)` only, and warm
starts and checkpoint resumes go through them.

Layout of an artifact (a zip; entries sorted, timestamps fixed):
- `meta.json`: what the model is (format, algo, env_id, timesteps, seed, weights, hyperparams...);
- `sb3.zip`: the model as `model.save` writes it (loadable with plain SB3, e.g. `PPO.load`);
- `vecnormalize.json`: the VecNormalize statistics (absent when training did not normalise).

Hash scheme: `model_hash` is the sha256 of the artifact's *content*, not of its bytes: the
canonical JSON of the metadata and of the normalisation statistics, and every tensor of every
`.pth` state dict in the SB3 zip (policy, optimisers, PyTorch variables), name, dtype, shape and
raw bytes, in sorted order. The SB3 zip also holds the pickled class parameters (which contain the
wall-clock start time and the Monitor's episode timestamps) and the host's system information;
those are left out on purpose, so the same training gives the same hash on any run and in any
process, while anything that changes what the model computes changes the hash.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.vec_env import VecNormalize

from workers.hyperparams import ALGORITHMS

FORMAT = "minsub-model/1"
_META = "meta.json"
_SB3 = "sb3.zip"
_NORM = "vecnormalize.json"
_FIXED_TIME = (1980, 1, 1, 0, 0, 0)
# Pickled entries of the SB3 zip that hold wall-clock times; left out of the saved model.
_SAVE_EXCLUDE = ("ep_info_buffer", "ep_success_buffer", "start_time")


@dataclass(frozen=True)
class NormStats:
    """VecNormalize's statistics, as plain arrays (what evaluation and warm starts need)."""

    obs_mean: np.ndarray
    obs_var: np.ndarray
    obs_count: float
    ret_mean: float
    ret_var: float
    ret_count: float
    clip_obs: float
    clip_reward: float
    gamma: float
    epsilon: float
    norm_obs: bool
    norm_reward: bool

    @classmethod
    def from_vecnormalize(cls, venv: VecNormalize) -> NormStats:
        obs_rms = venv.obs_rms
        if not isinstance(obs_rms, RunningMeanStd):
            raise TypeError("only Box observation spaces are supported (obs_rms is a dict)")
        return cls(
            obs_mean=np.array(obs_rms.mean, dtype=np.float64),
            obs_var=np.array(obs_rms.var, dtype=np.float64),
            obs_count=float(obs_rms.count),
            ret_mean=float(np.asarray(venv.ret_rms.mean)),
            ret_var=float(np.asarray(venv.ret_rms.var)),
            ret_count=float(venv.ret_rms.count),
            clip_obs=float(venv.clip_obs),
            clip_reward=float(venv.clip_reward),
            gamma=float(venv.gamma),
            epsilon=float(venv.epsilon),
            norm_obs=bool(venv.norm_obs),
            norm_reward=bool(venv.norm_reward),
        )

    def apply_to(self, venv: VecNormalize) -> None:
        """Copy these statistics into a VecNormalize (a warm start or a resume)."""
        obs_rms = RunningMeanStd(shape=self.obs_mean.shape)
        obs_rms.mean = self.obs_mean.copy()
        obs_rms.var = self.obs_var.copy()
        obs_rms.count = self.obs_count
        ret_rms = RunningMeanStd(shape=())
        ret_rms.mean = np.array(self.ret_mean, dtype=np.float64)
        ret_rms.var = np.array(self.ret_var, dtype=np.float64)
        ret_rms.count = self.ret_count
        venv.obs_rms = obs_rms  # type: ignore[assignment]  # SB3 annotates it as a dict
        venv.ret_rms = ret_rms

    def normalize_obs(self, obs: np.ndarray) -> np.ndarray:
        """VecNormalize.normalize_obs, with training off."""
        if not self.norm_obs:
            return obs
        scaled = (obs - self.obs_mean) / self._obs_scale
        return np.clip(scaled, -self.clip_obs, self.clip_obs)

    @cached_property
    def _obs_scale(self) -> np.ndarray:
        """``sqrt(obs_var + epsilon)``, once (an evaluation normalises every step's rows)."""
        return np.sqrt(self.obs_var + self.epsilon)

    def to_json(self) -> dict[str, Any]:
        return {
            "obs_mean": self.obs_mean.tolist(),
            "obs_var": self.obs_var.tolist(),
            "obs_count": self.obs_count,
            "ret_mean": self.ret_mean,
            "ret_var": self.ret_var,
            "ret_count": self.ret_count,
            "clip_obs": self.clip_obs,
            "clip_reward": self.clip_reward,
            "gamma": self.gamma,
            "epsilon": self.epsilon,
            "norm_obs": self.norm_obs,
            "norm_reward": self.norm_reward,
        }

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> NormStats:
        return cls(
            obs_mean=np.array(d["obs_mean"], dtype=np.float64),
            obs_var=np.array(d["obs_var"], dtype=np.float64),
            **{k: d[k] for k in d if k not in ("obs_mean", "obs_var")},
        )


@dataclass(frozen=True)
class LoadedModel:
    """An unpickled model, ready to act."""

    algo: str
    model: BaseAlgorithm
    norm: NormStats | None
    meta: Mapping[str, Any]

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The deterministic action for one (unnormalised) observation."""
        x = obs if self.norm is None else self.norm.normalize_obs(obs)
        action, _ = self.model.predict(x, deterministic=True)
        return np.asarray(action)


def _canonical(obj: Any) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def _fixed_zip(entries: Mapping[str, bytes]) -> bytes:
    """A zip of `entries`, sorted, with fixed timestamps (the same content gives the same bytes)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name in sorted(entries):
            info = zipfile.ZipInfo(name, date_time=_FIXED_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, entries[name])
    return buf.getvalue()


def _read_zip(data: bytes) -> dict[str, bytes]:
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            return {name: zf.read(name) for name in zf.namelist()}
    except zipfile.BadZipFile as exc:
        raise ValueError("not a model artifact (not a zip file)") from exc


def _entries(data: bytes) -> dict[str, bytes]:
    if not isinstance(data, bytes | bytearray | memoryview):
        raise TypeError(f"a model artifact is bytes, got {type(data).__name__}")
    entries = _read_zip(bytes(data))
    if _META not in entries or _SB3 not in entries:
        raise ValueError(f"not a model artifact (missing {_META} or {_SB3})")
    meta = json.loads(entries[_META])
    if meta.get("format") != FORMAT:
        raise ValueError(f"unknown model format {meta.get('format')!r}; expected {FORMAT!r}")
    return entries


def dump_model(
    model: BaseAlgorithm, vecnormalize: VecNormalize | None, *, meta: Mapping[str, Any]
) -> bytes:
    """The artifact of `model` (and its normalisation statistics), with `meta` (JSON-able)."""
    sb3 = io.BytesIO()
    model.save(sb3, exclude=list(_SAVE_EXCLUDE))
    full_meta = {**dict(meta), "format": FORMAT}
    entries = {
        _META: _canonical(full_meta),
        # Re-packed with fixed timestamps, so that identical content gives identical bytes.
        _SB3: _fixed_zip(_read_zip(sb3.getvalue())),
    }
    if vecnormalize is not None:
        entries[_NORM] = _canonical(NormStats.from_vecnormalize(vecnormalize).to_json())
    return _fixed_zip(entries)


def read_meta(data: bytes) -> dict[str, Any]:
    """The artifact's metadata (JSON only; no unpickling)."""
    meta: dict[str, Any] = json.loads(_entries(data)[_META])
    return meta


def read_norm(data: bytes) -> NormStats | None:
    """The artifact's normalisation statistics, or None (JSON only; no unpickling)."""
    entries = _entries(data)
    return NormStats.from_json(json.loads(entries[_NORM])) if _NORM in entries else None


def read_parameters(data: bytes) -> tuple[dict[str, Any], dict[str, Any]]:
    """(state dicts by SB3 name, PyTorch variables), via `torch.load(weights_only=True)` only."""
    sb3 = _entries(data)[_SB3]
    _, params, variables = load_from_zip_file(io.BytesIO(sb3), device="cpu", load_data=False)
    return params, dict(variables or {})


def load_model(data: bytes) -> LoadedModel:
    """Unpickle an artifact. Only for artifacts this system wrote (see the module docstring)."""
    entries = _entries(data)
    meta = json.loads(entries[_META])
    algo = meta["algo"]
    if algo not in ALGORITHMS:
        raise ValueError(f"model artifact: unknown algorithm {algo!r}")
    model = ALGORITHMS[algo].load(io.BytesIO(entries[_SB3]), device="cpu")
    norm = NormStats.from_json(json.loads(entries[_NORM])) if _NORM in entries else None
    return LoadedModel(algo=algo, model=model, norm=norm, meta=meta)


def _digest(obj: Any) -> Any:
    """A JSON-able stand-in for a (nested) state dict: tensors become their sha256."""
    if isinstance(obj, torch.Tensor):
        t = obj.detach().cpu().contiguous()
        raw = t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b""
        return {
            "dtype": str(t.dtype),
            "shape": list(t.shape),
            "sha256": hashlib.sha256(raw).hexdigest(),
        }
    if isinstance(obj, Mapping):
        return [[str(k), _digest(v)] for k, v in sorted(obj.items(), key=lambda kv: str(kv[0]))]
    if isinstance(obj, list | tuple):
        return [_digest(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return repr(obj)
    if obj is None or isinstance(obj, bool | int | float | str):
        return obj
    raise TypeError(f"cannot hash a {type(obj).__name__} in a state dict")


def model_hash(data: bytes) -> str:
    """sha256 hex of the artifact's content (module docstring: what is in, what is out)."""
    return _content_hash(data, meta=True)


def parameters_hash(data: bytes) -> str:
    """sha256 hex of what the model computes (parameters, variables, normalisation), without
    the metadata: equal for two trainings whose results are equal, whatever their recorded
    versions or numeric pin."""
    return _content_hash(data, meta=False)


def _content_hash(data: bytes, *, meta: bool) -> str:
    entries = _entries(data)
    params, variables = read_parameters(data)
    content = {
        "norm": json.loads(entries[_NORM]) if _NORM in entries else None,
        "params": _digest(params),
        "variables": _digest(variables),
    }
    if meta:
        content["meta"] = json.loads(entries[_META])
    return hashlib.sha256(_canonical(content)).hexdigest()
