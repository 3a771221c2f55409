"""The side-by-side evaluator: each row of a batched policy call, and so each episode, is bit for
bit what the one-episode-at-a-time evaluator with ``predict`` per step gives."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.nn import functional as F

from workers.batched import BatchedPolicy, RowExactLinear, batched_width, row_exact_linear
from workers.envs import make
from workers.learners import OFF_POLICY
from workers.model_bytes import load_model
from workers.rollout import rollouts
from workers.training import GROUP_EPISODES, TrainSpec, episode_groups, evaluate, train

CURSOR = "minsub/CursorPointing-v0"


def _bits(t: torch.Tensor) -> bytes:
    return t.contiguous().view(torch.uint8).numpy().tobytes()


@pytest.mark.parametrize(
    ("inp", "out"),
    # BipedalWalker's PPO (24 -> 64 -> 64 -> 4), the zoo's TD3/SAC (400, 300), the cursor's
    # (32, 2), and narrow layers that bmm computes with a loop of its own or not at all alike.
    [(24, 64), (64, 64), (64, 4), (24, 400), (400, 300), (300, 4), (32, 2), (64, 1), (8, 8)],
)
@pytest.mark.parametrize("n", [2, 3, 17, 64])
def test_each_row_of_a_batch_has_the_bits_of_a_one_row_linear(inp: int, out: int, n: int) -> None:
    gen = torch.Generator().manual_seed(n * 7 + inp)
    weight, bias = torch.randn(out, inp, generator=gen), torch.randn(out, generator=gen)
    x = torch.randn(n, inp, generator=gen) * 3
    rows = torch.cat([F.linear(x[i : i + 1], weight, bias) for i in range(n)])
    assert _bits(row_exact_linear(x, weight, bias)) == _bits(rows)
    layer = torch.nn.Linear(inp, out)
    with torch.no_grad():
        layer.weight.copy_(weight)
        layer.bias.copy_(bias)
    assert _bits(RowExactLinear.of(layer)(x)) == _bits(rows)


def test_a_plain_batched_linear_would_round_otherwise() -> None:
    """Why the evaluator needs RowExactLinear: one n-row product rounds unlike n 1-row ones."""
    gen = torch.Generator().manual_seed(0)
    weight, bias = torch.randn(64, 24, generator=gen), torch.randn(64, generator=gen)
    x = torch.randn(20, 24, generator=gen) * 3
    rows = torch.cat([F.linear(x[i : i + 1], weight, bias) for i in range(20)])
    assert _bits(F.linear(x, weight, bias)) != _bits(rows)
    assert batched_width(24, 64, torch.float32, True) == 64  # no padding needed at this shape


@pytest.fixture(
    scope="module",
    # The off-policy learners squash their actions (predict unscales them); training them takes
    # seconds.
    params=[
        "ppo",
        *(pytest.param(name, marks=pytest.mark.slow) for name in OFF_POLICY),
    ],
)
def cursor_model(request: pytest.FixtureRequest) -> bytes:
    # PPO on the cursor env normalises its observations (VecNormalize statistics in the model).
    # Seed 4: every learner's episodes end at different steps (TQC's all ran to the time limit
    # with seed 3).
    spec = TrainSpec(env_id=CURSOR, weights={}, seed=4, timesteps=384, algo=request.param)
    return train(spec).model


def test_side_by_side_episodes_are_the_sequential_ones_on_the_cursor(cursor_model: bytes) -> None:
    loaded = load_model(cursor_model)
    policy = BatchedPolicy(loaded)
    assert policy.exact
    assert (loaded.norm is not None) == (loaded.algo == "ppo")
    seeds = list(range(40, 56))
    side_by_side = evaluate(policy, CURSOR, seeds)
    assert side_by_side == evaluate(cursor_model, CURSOR, seeds, side_by_side=False)
    assert len({e.length for e in side_by_side}) > 1  # episodes drop out at different steps


def test_the_groups_an_evaluation_runs_in_change_no_episode(cursor_model: bytes) -> None:
    """`evaluate` runs its episodes in groups (`GROUP_EPISODES`); all of them side by side at once
    gives the same records."""
    policy = BatchedPolicy(load_model(cursor_model))
    seeds = list(range(40, 40 + 3 * GROUP_EPISODES + 1))
    assert len(episode_groups(seeds)) > 1
    at_once = [r.record for r in rollouts(policy, [make(CURSOR) for _ in seeds], CURSOR, seeds)]
    assert evaluate(policy, CURSOR, seeds) == at_once


@pytest.mark.parametrize(
    ("count", "most", "sizes"),
    [
        (20, 5, [5, 5, 5, 5]),
        (7, 5, [4, 3]),
        (5, 5, [5]),
        (1, 5, [1]),
        (0, 5, []),
        (11, 4, [4, 4, 3]),
    ],
)
def test_episode_groups_are_the_fewest_of_near_equal_size(
    count: int, most: int, sizes: list[int]
) -> None:
    seeds = list(range(100, 100 + count))
    groups = episode_groups(seeds, most)
    assert [len(g) for g in groups] == sizes
    assert [s for g in groups for s in g] == seeds  # in order, each once


def test_episode_groups_refuse_groups_of_no_episode() -> None:
    with pytest.raises(ValueError, match="group_episodes"):
        episode_groups([1, 2, 3], 0)


def test_a_policy_whose_batch_differs_from_predict_falls_back(
    cursor_model: bytes, monkeypatch: pytest.MonkeyPatch
) -> None:
    forward = BatchedPolicy._forward

    def off_by_an_ulp(self: BatchedPolicy, obs: np.ndarray) -> np.ndarray:
        actions = forward(self, obs)
        return np.nextafter(actions, np.inf, dtype=actions.dtype)

    monkeypatch.setattr(BatchedPolicy, "_forward", off_by_an_ulp)
    loaded = load_model(cursor_model)
    policy = BatchedPolicy(loaded)
    assert not policy.exact
    obs = np.random.default_rng(0).standard_normal((4, *loaded.model.observation_space.shape))
    expected = np.stack([loaded.act(row) for row in obs])
    assert _bits(torch.from_numpy(policy(obs))) == _bits(torch.from_numpy(expected))


def test_mlp_actors_run_as_plain_functions_and_others_through_their_predict(
    cursor_model: bytes,
) -> None:
    loaded = load_model(cursor_model)
    assert BatchedPolicy(loaded).plain == (loaded.algo in ("ppo", "td3"))


def test_a_policy_with_other_layers_goes_through_its_own_predict(cursor_model: bytes) -> None:
    """An activation the plain chain does not know: the policy's own forward, the same episodes
    (batched where that gives predict's bits; ELU's vector kernel can round otherwise, and then
    the row-by-row fallback does)."""
    loaded = load_model(cursor_model)
    for module in list(loaded.model.policy.modules()):
        for name, child in list(module.named_children()):
            if type(child) in (torch.nn.Tanh, torch.nn.ReLU):
                setattr(module, name, torch.nn.ELU())
    policy = BatchedPolicy(loaded)
    assert not policy.plain
    seeds = list(range(40, 48))
    assert evaluate(policy, CURSOR, seeds) == evaluate(loaded, CURSOR, seeds, side_by_side=False)


@pytest.mark.slow
def test_side_by_side_episodes_are_the_sequential_ones_on_bipedal_walker() -> None:
    """A PPO model with VecNormalize statistics, on both BipedalWalker envs."""
    spec = TrainSpec(
        "BipedalWalker-v3", {}, seed=1, timesteps=1024, hyperparams={"n_envs": 2, "n_steps": 256}
    )
    data = train(spec).model
    loaded = load_model(data)
    assert loaded.norm is not None
    policy = BatchedPolicy(loaded)
    assert policy.exact
    for env_id in ("BipedalWalker-v3", "BipedalWalkerHardcore-v3"):
        seeds = list(range(7))
        side_by_side = evaluate(policy, env_id, seeds)
        assert side_by_side == evaluate(loaded, env_id, seeds, side_by_side=False), env_id
