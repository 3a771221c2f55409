"""From a preset, a file and `--set` flags to one checked `ExperimentConfig`: the config's own
validation (`orchestrator.config`), then the checks that need the environment, the learner and
the demonstrators' files. Nothing is written before these pass (`ConfigError`, exit code 2).

Apart from `orchestrator.config` so that the config stays a leaf of the package: these checks
read the demonstrators (`orchestrator.demonstrators`), which import the config.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from orchestrator.config import (
    ConfigError,
    ExperimentConfig,
    deep_merge,
    preset_dict,
    resolved_features,
)
from orchestrator.preset_names import DEFAULT_PRESET


def nest_dotted(dotted: dict[str, Any]) -> dict[str, Any]:
    """Dotted keys (`minsub.lam`) as nested tables (`{"minsub": {"lam": ...}}`), in key order."""
    nested: dict[str, Any] = {}
    for key, value in dotted.items():
        node = nested
        *parents, leaf = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                # `a=1` and `a.b=2` together: `a` cannot be both a value and a table.
                raise ConfigError(f"{key!r}: {part!r} is set to a value, not a table")
        node[leaf] = value
    return nested


def parse_sets(values: list[str]) -> dict[str, Any]:
    """`--set a.b=value` pairs as nested overrides; values are TOML (`3`, `0.1`, `"x"`, `[1, 2]`),
    and anything that is not TOML is taken as a string. A key given twice takes the last value."""
    dotted: dict[str, Any] = {}
    for item in values:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"--set expects key=value, got {item!r}")
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw
        dotted[key] = value
    return nest_dotted(dotted)


def _format_validation_error(error: ValidationError) -> str:
    first = error.errors()[0]
    where = ".".join(str(part) for part in first["loc"]) or "config"
    message = first["msg"]
    if first["type"] == "extra_forbidden":
        message = "unknown key"
    more = f" (and {error.error_count() - 1} more)" if error.error_count() > 1 else ""
    return f"invalid config: {where}: {message}{more}"


def load_config(
    *,
    preset: str | None = None,
    file: Path | None = None,
    overrides: dict[str, Any] | None = None,
) -> tuple[ExperimentConfig, str]:
    """The config of preset, then file, then overrides (validated against the model and the
    environment), and the name of the preset it builds on.

    A file may name the preset it builds on (`preset = "smoke"`, as `config show` writes it);
    `preset` here must then agree with it or be None; with neither, it is `DEFAULT_PRESET`.
    Tables (`[minsub]`, `[pool]`, `hyperparams`, ...) merge key by key; lists and scalars are
    replaced. The file is read once.
    """
    from_file: dict[str, Any] = {}
    if file is not None:
        if not file.is_file():
            raise ConfigError(f"config file {str(file)!r} does not exist")
        try:
            from_file = tomllib.loads(file.read_text())
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"config file {str(file)!r} is not valid TOML: {exc}") from exc
        based_on = from_file.pop("preset", None)
        if based_on is not None and preset is not None and based_on != preset:
            raise ConfigError(
                f"config file {str(file)!r} builds on preset {based_on!r}, not {preset!r}: "
                "leave out --preset or change the file's `preset`"
            )
        preset = preset or based_on
    preset = preset or DEFAULT_PRESET
    shipped = preset_dict(preset)
    data = deep_merge(deep_merge(shipped, from_file), overrides or {})
    try:
        config = ExperimentConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_format_validation_error(exc)) from None
    # What `check_hyperparams` checks is a function of LEARNER_KEYS alone, and a test checks every
    # preset's: a config that keeps its preset's need not import SB3 and torch (2 s of the 3.5 s
    # `config show` took).
    check_environment(config, learner=any(data.get(k) != shipped.get(k) for k in LEARNER_KEYS))
    if config.pool.demonstrators:
        # Here, not at the top: a config without demonstrators loads no database models.
        from orchestrator.demonstrators import check_demonstrators

        check_demonstrators(config)
    return config, preset


def build_config(
    *,
    preset: str | None = None,
    file: Path | None = None,
    overrides: dict[str, Any] | None = None,
) -> ExperimentConfig:
    """The config of `load_config`, without the name of its preset."""
    return load_config(preset=preset, file=file, overrides=overrides)[0]


def check_environment(config: ExperimentConfig, *, learner: bool = True) -> None:
    """The env has an adapter, and every feature and weight names one of its components; with
    `learner`, the learner accepts the hyperparameters too (`check_hyperparams`)."""
    from workers.envs import adapter_for, check_features

    try:
        adapter = adapter_for(config.env_id)
        for extra in config.extra_eval_envs:
            adapter_for(extra)
        check_features(config.env_id, resolved_features(config))
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    components = set(adapter.components)
    named = {
        "fixed_weights": set(config.fixed_weights),
        "minsub.w0": set(config.minsub.w0 or {}),
        **{f"pool.novices[{n.name}].weights": set(n.weights) for n in config.pool.novices},
    }
    for where, keys in named.items():
        unknown = sorted(keys - components)
        if unknown:
            raise ConfigError(
                f"invalid config: {where}: unknown component {unknown[0]!r} of {config.env_id} "
                f"(components: {', '.join(adapter.components)})"
            )
    if config.minsub.w0 is not None and set(config.minsub.w0) != set(resolved_features(config)):
        raise ConfigError("invalid config: minsub.w0 must give a weight for every feature")
    if learner:
        check_hyperparams(config)


LEARNER_KEYS = ("algo", "env_id", "hyperparams", "pool")
"""The config keys `check_hyperparams` reads (`pool` for `pool.algo` and `pool.hyperparams`)."""


def check_hyperparams(config: ExperimentConfig) -> None:
    """The learners accept their hyperparameters on the env (the run's `hyperparams`, the
    novices' `pool.hyperparams`): known keys, valid values, plain JSON data (what every job's
    spec checks again, here before anything is written)."""
    from workers.hyperparams import check_overrides  # SB3's constructors name the known keys

    novice_algo, novice_hyperparams = config.novice_learner()
    learners = {"": (config.algo, dict(config.hyperparams))}
    if config.pool.novices and (novice_algo, novice_hyperparams) != learners[""]:
        learners["pool: "] = (novice_algo, novice_hyperparams)
    for where, (algo, hyperparams) in learners.items():
        try:
            check_overrides(algo, config.env_id, hyperparams)
        except ValueError as exc:
            raise ConfigError(f"invalid config: {where}{exc}") from None
