"""The BipedalWalker defaults are the installed rl-baselines3-zoo's own entries
(`workers.hyperparams`): read off its hyperparameter files, which the lock pins with rl_zoo3."""

from __future__ import annotations

import ast
import copy
import importlib.util
from pathlib import Path
from typing import Any

import pytest

from workers.hyperparams import DEFAULTS, check_overrides, resolve
from workers.learners import BY_NAME, OFF_POLICY
from workers.specs import TrainSpec
from workers.training import build_model

ZOO_ONLY = frozenset({"n_timesteps"})
"""The zoo's training budget: the spec's `timesteps` here, not a hyperparameter."""
ZOO_ENVS = ("BipedalWalker-v3", "BipedalWalkerHardcore-v3")


def zoo_entry(algo: str, env_id: str) -> dict[str, Any]:
    """The installed zoo's entry for (algo, env_id), its `policy_kwargs` ("dict(...)", which the
    zoo evaluates as Python) read as data."""
    yaml = pytest.importorskip("yaml")
    spec = importlib.util.find_spec("rl_zoo3")  # found, not imported: the zoo loads SB3 and gym
    if spec is None or not spec.submodule_search_locations:
        pytest.skip("rl_zoo3 is not installed (the dev extra)")
    folder = Path(next(iter(spec.submodule_search_locations))) / "hyperparams"
    entry = dict(yaml.safe_load((folder / f"{algo}.yml").read_text())[env_id])
    if isinstance(entry.get("policy_kwargs"), str):
        call = ast.parse(entry["policy_kwargs"], mode="eval").body
        assert isinstance(call, ast.Call) and isinstance(call.func, ast.Name), entry
        assert call.func.id == "dict" and not call.args, entry
        entry["policy_kwargs"] = {k.arg: ast.literal_eval(k.value) for k in call.keywords}
    return {key: value for key, value in entry.items() if key not in ZOO_ONLY}


@pytest.mark.parametrize("env_id", ZOO_ENVS)
@pytest.mark.parametrize("algo", list(BY_NAME))
def test_the_defaults_are_the_installed_zoos_entries(algo: str, env_id: str) -> None:
    assert DEFAULTS[env_id][algo] == zoo_entry(algo, env_id)


@pytest.mark.parametrize("env_id", ZOO_ENVS)
@pytest.mark.parametrize("algo", OFF_POLICY)
def test_sb3_builds_the_off_policy_defaults_as_the_zoo_wrote_them(algo: str, env_id: str) -> None:
    """What SB3 made of them: one gradient step per env step for TD3 (not one per episode, as an
    older zoo had), and SAC's and TQC's gSDE with `use_expln` on BipedalWalker-v3."""
    built = build_model(TrainSpec(env_id=env_id, weights={}, seed=0, timesteps=1, algo=algo))
    try:
        model: Any = built.model
        zoo = zoo_entry(algo, env_id)
        assert (model.train_freq.frequency, model.train_freq.unit.value) == (
            zoo["train_freq"],
            "step",
        )
        assert model.gradient_steps == zoo.get("gradient_steps", 1)  # SB3's own default: 1
        assert model.buffer_size == zoo["buffer_size"] and model.gamma == zoo["gamma"]
        if algo in ("sac", "tqc"):
            assert model.policy.actor.use_sde == zoo.get("use_sde", False)
            assert getattr(model.policy.actor, "use_expln", False) == zoo["policy_kwargs"].get(
                "use_expln", False
            )
    finally:
        built.venv.close()


@pytest.mark.parametrize("algo", list(BY_NAME))
def test_resolve_hands_out_a_copy_the_defaults_do_not_share(algo: str) -> None:
    """A check reads the defaults in place (`check_overrides`); `resolve` must still give each
    caller its own nested values, or a caller's change would reach every later job."""
    env_id = "BipedalWalker-v3"
    before, expected = copy.deepcopy(DEFAULTS), resolve(algo, env_id, {})
    overrides = {"policy_kwargs": {"net_arch": [8]}}
    assert check_overrides(algo, env_id, overrides) == overrides
    handed_out = [resolve(algo, env_id, {}), resolve(algo, env_id, overrides)]
    nested = [v for hp in handed_out for v in hp.values() if isinstance(v, dict | list)]
    assert nested  # policy_kwargs at least
    for value in nested:
        value.clear()
    assert resolve(algo, env_id, {}) == expected
    assert before == DEFAULTS
    assert overrides == {"policy_kwargs": {"net_arch": [8]}}
