"""The experiment config: presets, precedence, and refusals with a message that names the field."""

from __future__ import annotations

from pathlib import Path

import pytest

from orchestrator.config import ConfigError, ExperimentConfig, config_to_toml
from orchestrator.loading import build_config, check_hyperparams
from orchestrator.preset_names import PRESETS
from orchestrator.seeding import derive_seed, eval_seeds


@pytest.mark.parametrize("preset", PRESETS)
def test_every_preset_validates_and_round_trips_through_toml(preset: str, tmp_path: Path) -> None:
    config = build_config(preset=preset)
    path = tmp_path / "c.toml"
    path.write_text(config_to_toml(config, preset=preset))
    assert build_config(file=path) == config  # the file names its preset
    assert build_config(preset=preset, file=path) == config


@pytest.mark.parametrize(
    "selection",
    [{"max_episodes": None}, {"max_episodes": 5}, {"max_episodes": 30, "round_episodes": 10}],
)
def test_a_selection_rule_round_trips_through_toml_over_a_sequential_preset(
    selection: dict[str, object], tmp_path: Path
) -> None:
    """The smoke preset decides sequentially (up to 20); unset, `max_episodes` is the fixed rule,
    and a shown config says so in a way that reads back (TOML has no null)."""
    config = build_config(preset="smoke", overrides={"selection": selection})
    assert config.selection_rule().sequential == (selection["max_episodes"] == 30)
    path = tmp_path / "c.toml"
    path.write_text(config_to_toml(config, preset="smoke"))
    assert build_config(file=path) == config


@pytest.mark.parametrize("preset", PRESETS)
def test_every_presets_hyperparameters_suit_its_learner(preset: str) -> None:
    """`load_config` checks the hyperparameters only once the config changes the learner from
    its preset's (`LEARNER_KEYS`; SB3 and torch cost `config show` 2 s): this checks the rest."""
    check_hyperparams(build_config(preset=preset))


@pytest.mark.parametrize(
    "overrides",
    [
        {"algo": "sac"},  # quick's n_steps and clip_range are PPO's
        {"hyperparams": {"bogus_key": 1}},
        {"hyperparams": {"n_envs": 0}},
    ],
)
def test_a_learner_changed_from_the_presets_is_checked(overrides: dict[str, object]) -> None:
    with pytest.raises(ConfigError, match="hyperparams"):
        build_config(preset="quick", overrides=overrides)


def test_a_file_builds_on_the_preset_it_names(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text('preset = "smoke"\niterations = 2\n')
    config = build_config(file=path)
    assert config.env_id == "minsub/CursorPointing-v0" and config.iterations == 2
    assert config.hyperparams == {}  # nothing of the default preset's PPO settings leaks in
    with pytest.raises(ConfigError, match="builds on preset 'smoke', not 'quick'"):
        build_config(preset="quick", file=path)


def test_quick_is_the_default_preset_on_bipedal_walker() -> None:
    config = build_config()
    assert config.name == "quick" and config.env_id == "BipedalWalker-v3"
    assert [n.weights for n in config.pool.novices] == [
        {},
        {"torque": -1.0},
        {"fall": 0.0},
        {"progress": 0.5},
    ]


def test_the_file_overrides_the_preset_and_flags_override_the_file(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text("iterations = 9\ncandidates = 3\n[minsub]\nsv_cap = 0.1\n")
    config = build_config(preset="smoke", file=path, overrides={"iterations": 4})
    assert (config.iterations, config.candidates, config.minsub.sv_cap) == (4, 3, 0.1)
    assert config.env_id == "minsub/CursorPointing-v0"  # from the preset
    assert config.minsub.lam == 0.01  # the model's default


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"min_candidates": 3, "candidates": 2}, "min_candidates (3) exceeds candidates (2)"),
        ({"minsub": {"alpha_min": 5.0, "alpha_max": 1.0}}, "alpha_min (5.0) exceeds alpha_max"),
        ({"minsub": {"sv_cap": 0.0}}, "minsub.sv_cap"),
        ({"minsub": {"w0": {"time": 1.0}}}, "w0 must give a weight for every feature"),
        ({"fixed_weights": {"speed": 1.0}}, "unknown component 'speed'"),
        (
            {"pool": {"novices": [{"name": "x", "weights": {"speed": 2.0}}]}},
            "pool.novices[x].weights",
        ),
        ({"pool": {"novices": []}}, "pool.novices"),
        ({"extra_eval_envs": ["Nope-v1"]}, "Nope-v1"),
        ({"demonstrations": "videos"}, "demonstrations"),
        ({"selection": {"max_episodes": 4}}, "selection.max_episodes (4) is below eval_episodes"),
        ({"eval_episodes": 1}, "sequential selection needs eval_episodes >= 2"),
        ({"selection": {"confidence": 1.0}}, "selection.confidence"),
    ],
)
def test_refusals_name_the_field(overrides: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError) as err:
        build_config(preset="smoke", overrides=overrides)
    assert message in str(err.value)


def test_every_field_has_a_docstring() -> None:
    from orchestrator.config import MinSubConfig, NoviceConfig, PoolConfig

    for model in (ExperimentConfig, MinSubConfig, PoolConfig, NoviceConfig):
        for name, field in model.model_fields.items():
            assert field.description, f"{model.__name__}.{name} has no docstring"


def test_seeds_are_derived_from_what_they_are_for() -> None:
    assert derive_seed(0, "candidate", 1, 0) == derive_seed(0, "candidate", 1, 0)
    seeds = {derive_seed(0, "candidate", t, i) for t in range(10) for i in range(4)}
    assert len(seeds) == 40 and all(0 <= s < 2**31 for s in seeds)
    assert derive_seed(1, "candidate", 0, 0) != derive_seed(0, "candidate", 0, 0)
    assert eval_seeds(0, 5) == eval_seeds(0, 10)[:5]
