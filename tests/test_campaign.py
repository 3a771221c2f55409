"""The campaign driver's plans (`results/campaign.py`): every step's config is one `launch`
accepts, the budgets the equal-budget arms get are the runs' they copy, and no step waits on a
run that is not before it in the plan."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from orchestrator.loading import load_config
from results import campaign

MINSUB_STEPS = {"pool_init": 600_000, "candidate": 1_003_520}
TD3_STEPS = {"pool_init": 600_000, "candidate": 600_000}
FINAL_WEIGHTS = {"progress": 1.25, "torque": 0.5, "fall": 2.0}


class StubCampaign(campaign.Campaign):
    """What the configs read of the database, made up: every source run done with these steps."""

    def steps_by_kind(self, name: str) -> dict[str, int]:
        return dict(TD3_STEPS if name.startswith("td3/") else MINSUB_STEPS)

    def final_weights(self, name: str) -> dict[str, float]:
        return dict(FINAL_WEIGHTS)


def _steps(plan: str) -> list[Any]:
    # `experts/` export models from the database and `bc` clones a run's R: not here.
    return [s for s in campaign.PLANS[plan]() if not s.name.startswith(("experts/", "bc"))]


@pytest.mark.parametrize("plan", sorted(campaign.PLANS))
def test_every_step_is_a_valid_config_after_the_runs_it_needs(plan: str, tmp_path: Path) -> None:
    steps = campaign.PLANS[plan]()
    names = [s.name for s in steps]
    assert len(set(names)) == len(names)
    for i, step in enumerate(steps):
        assert set(step.after) <= set(names[:i]), step.name
        assert step.workers in (1, 2)
    c = StubCampaign(tmp_path)
    for step in _steps(plan):
        table = step.config(c)
        config, _ = load_config(
            preset=table["preset"], overrides={k: v for k, v in table.items() if k != "preset"}
        )
        assert "BipedalWalkerHardcore-v3" in config.extra_eval_envs, step.name
        assert config.env_id == "BipedalWalker-v3"
        # The first campaign decided on 5 episodes; the second campaign as the preset does.
        fixed = config.selection.max_episodes == config.eval_episodes
        assert fixed == (plan == "first"), step.name


def test_the_equal_budget_arms_get_the_runs_steps_they_copy(tmp_path: Path) -> None:
    c = StubCampaign(tmp_path)
    steps = {s.name: s for s in campaign.second_steps()}
    minsub_total = sum(MINSUB_STEPS.values())
    for name in ("ppo/seed=0", "final-weights/seed=1"):
        table = steps[name].config(c)
        budget = table["iterations"] * table["candidate_timesteps"]
        # Whole rollouts of 8 x 256 steps in every checkpoint: at most one rollout per checkpoint
        # more than the MinSub run had.
        assert minsub_total <= budget < minsub_total + table["iterations"] * campaign.ROLLOUT
        assert table["candidate_timesteps"] % campaign.ROLLOUT == 0
        assert 150_000 <= table["candidate_timesteps"] <= 300_000
        assert table["candidates"] == 1 and table["minsub"]["eta0"] == 0.0
    assert steps["final-weights/seed=1"].config(c)["minsub"]["w0"] == FINAL_WEIGHTS
    assert steps["ppo/seed=0"].config(c)["report_episodes"] == 100
    td3 = steps["td3-plain/seed=0"].config(c)
    assert (td3["preset"], td3["iterations"], td3["candidate_timesteps"]) == ("td3", 6, 100_000)
    assert steps["iteration-0/seed=3"].config(c)["iterations"] == 1


def test_a_chain_splits_its_total_into_whole_rollouts_near_the_checkpoint() -> None:
    # 1,603,520 steps are 783 rollouts of 2,048: 9 checkpoints of 87 split them exactly.
    exact = campaign.chain(seed=0, w0={}, total=1_603_520)
    assert (exact["iterations"], exact["candidate_timesteps"]) == (9, 87 * 2_048)
    # 782 rollouts (1,600,000 steps rounded up) have no split in range: 8 of 98, about 200,000.
    odd = campaign.chain(seed=0, w0={}, total=1_600_000)
    assert (odd["iterations"], odd["candidate_timesteps"]) == (8, 98 * 2_048)
    td3 = campaign.chain(seed=0, w0={}, total=600_000, rollout=1, checkpoint=100_000)
    assert (td3["iterations"], td3["candidate_timesteps"]) == (6, 100_000)
