"""Deterministic actions for many observations in one policy call, each row bit for bit what
``model.predict(row, deterministic=True)`` gives for that row alone.

Why this is not simply ``policy(batch)``: a float32 matrix product rounds differently with the
number of rows. MKL computes a 1-row ``linear`` (what ``predict`` on one observation does) with
another kernel than an n-row one, so a plain batched forward moves actions by an ulp or so, and
an episode, being a chaotic function of its actions, diverges. Every stored episode
would change, and reuse by job key would mix two evaluators' results.

:class:`RowExactLinear` keeps the 1-row rounding: it stands in for each ``nn.Linear`` of a copy
of the policy and computes an n-row input as one ``baddbmm`` over n 1-row products, which MKL
computes with the kernel of the 1-row ``linear`` (the same bits, whatever n is). That holds for
most layer shapes but not all (bmm takes a loop of its own for products under 400 multiply-adds,
so narrow layers are zero-padded; some, such as 64 -> 1 or 2, differ even then), so each
``(in, out, dtype)`` shape is checked once per process on probe rows, and a shape for which no
batched form gives the 1-row bits is computed row by row.
:class:`BatchedPolicy` then checks the whole policy once per model, on probe observations,
against ``predict`` row by row (elementwise kernels can round a vector's tail otherwise); if any
bit differs it falls back to ``predict`` per row. For an MLP actor on flat observations (PPO's
Gaussian mean, TD3's ``mu``) the forward pass is a chain of plain torch functions, no Module
calls: in the side-by-side loop each call runs after the envs' steps have taken the cache, so
what a call touches, more than what it computes, is its cost. The probes are a check, not a
proof: the tests compare whole episodes of both evaluators (CursorPointing, BipedalWalker, PPO
with normalisation, TD3, SAC).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from copy import deepcopy

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.distributions import DiagGaussianDistribution
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.td3.policies import TD3Policy
from torch.nn import functional as F

from workers.model_bytes import LoadedModel

__all__ = ["BatchedPolicy", "RowExactLinear", "row_exact_linear"]

_BMM_MIN_PRODUCT = 400
"""torch's bmm uses its own loop, not MKL, below this many multiply-adds per product."""
_PROBE_ROWS = 33
"""Rows per probe: more than 2 vector widths, so every row alignment of a tail is seen."""


def _per_row(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    return torch.cat([F.linear(x[i : i + 1], weight, bias) for i in range(x.shape[0])])


def _padded(
    weight: torch.Tensor, bias: torch.Tensor | None, width: int
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """`weight` (out, in) and `bias` with zero output rows up to `width` (contiguous)."""
    out, inp = weight.shape
    if width == out:
        return weight.contiguous(), bias
    w = torch.cat([weight, weight.new_zeros(width - out, inp)])
    b = None if bias is None else torch.cat([bias, bias.new_zeros(width - out)])
    return w, b


Operands = tuple[torch.Tensor, torch.Tensor | None]
"""The weight, transposed and expanded to (n, in, width), and the bias expanded to (n, 1, width)."""


def _operands(weight: torch.Tensor, bias: torch.Tensor | None, n: int) -> Operands:
    """The batched product's operands for n rows: views of `weight` and `bias`, not copies."""
    w = weight.t().expand(n, weight.shape[1], weight.shape[0])
    return w, None if bias is None else bias.expand(n, 1, bias.shape[0])


def _bmm_rows(x: torch.Tensor, operands: Operands, out: int) -> torch.Tensor:
    """``linear`` as n 1-row products in one batched matrix product: shape (n, out)."""
    w, b = operands
    if b is None:
        return torch.bmm(x.unsqueeze(1), w)[:, 0, :out]
    return torch.baddbmm(b, x.unsqueeze(1), w)[:, 0, :out]


def _same_bits(a: torch.Tensor, b: torch.Tensor) -> bool:
    return a.shape == b.shape and bool(torch.equal(a.view(torch.uint8), b.view(torch.uint8)))


_WIDTHS: dict[tuple[int, int, torch.dtype, bool], int | None] = {}


def batched_width(inp: int, out: int, dtype: torch.dtype, bias: bool) -> int | None:
    """The output width (`out`, or `out` zero-padded) at which :func:`_bmm_rows` gives the
    1-row bits for a layer of this shape, or None where no width does.

    Checked once per process on probe weights and rows: which kernel MKL takes, and so the
    rounding, depends on the shapes and the numeric path, not on the values."""
    key = (inp, out, dtype, bias)
    if key not in _WIDTHS:
        gen = torch.Generator().manual_seed(inp * 1_000_003 + out)
        w = torch.randn(out, inp, generator=gen, dtype=dtype)
        b = torch.randn(out, generator=gen, dtype=dtype) if bias else None
        probes = [torch.randn(n, inp, generator=gen, dtype=dtype) for n in (2, 5, _PROBE_ROWS)]
        expected = [_per_row(x, w, b) for x in probes]
        _WIDTHS[key] = None
        for width in dict.fromkeys((out, max(out, -(-_BMM_MIN_PRODUCT // inp)))):
            wp, bp = _padded(w, b, width)
            if all(
                _same_bits(_bmm_rows(x, _operands(wp, bp, len(x)), out), e)
                for x, e in zip(probes, expected, strict=True)
            ):
                _WIDTHS[key] = width
                break
    return _WIDTHS[key]


def row_exact_linear(
    x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None
) -> torch.Tensor:
    """``F.linear(x, weight, bias)`` for a 2-D `x` of n rows, each row rounded as a 1-row call."""
    return RowExactLinear(weight, bias)(x)


class RowExactLinear(torch.nn.Module):
    """A linear layer (fixed parameters) that computes each row of a batch with the bits of a
    1-row ``F.linear`` call, with the padded weights made once and their batched views once per
    batch size. ``RowExactLinear.of(linear)`` stands in for an ``nn.Linear``."""

    def __init__(self, weight: torch.Tensor, bias: torch.Tensor | None) -> None:
        super().__init__()
        self.weight, self.bias = weight, bias
        out, inp = weight.shape
        self.out = out
        width = batched_width(inp, out, weight.dtype, bias is not None)
        self.wide = None if width is None else _padded(weight, bias, width)
        self._operands: dict[int, Operands] = {}

    @classmethod
    def of(cls, linear: torch.nn.Linear) -> RowExactLinear:
        return cls(linear.weight.detach(), None if linear.bias is None else linear.bias.detach())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n = x.shape[0]
        if x.dim() != 2 or n < 2:
            return F.linear(x, self.weight, self.bias)
        if self.wide is None:
            return _per_row(x, self.weight, self.bias)
        if n not in self._operands:
            self._operands[n] = _operands(*self.wide, n)
        return _bmm_rows(x, self._operands[n], self.out)


def _row_exact_copy(policy: BasePolicy) -> BasePolicy:
    """A copy of `policy` in eval mode with every ``nn.Linear`` a :class:`RowExactLinear`."""
    copy = deepcopy(policy)
    copy.set_training_mode(False)
    for module in list(copy.modules()):
        for name, child in list(module.named_children()):
            if type(child) is torch.nn.Linear:
                setattr(module, name, RowExactLinear.of(child))
    return copy


Layer = Callable[[torch.Tensor], torch.Tensor]

_ACTIVATIONS: dict[type[torch.nn.Module], Layer] = {
    torch.nn.Tanh: torch.tanh,  # what nn.Tanh.forward calls
    torch.nn.ReLU: torch.relu,  # nn.ReLU.forward without inplace
}


def _layers(modules: Sequence[torch.nn.Module]) -> list[Layer] | None:
    """`modules` (RowExactLinear and activations, in order) as plain functions, or None."""
    layers: list[Layer] = []
    for module in modules:
        if isinstance(module, RowExactLinear):
            layers.append(module.forward)
        elif type(module) in _ACTIVATIONS:
            layers.append(_ACTIVATIONS[type(module)])
        else:
            return None
    return layers


def _deterministic_chain(policy: BasePolicy) -> list[Layer] | None:
    """The deterministic action of a flat-observation MLP policy as a chain of plain functions
    (no Module calls, no distribution object), or None for any other policy.

    A Gaussian actor-critic's deterministic action is its mean, ``action_net(policy_net(obs))``
    (ActorCriticPolicy.get_distribution, then DiagGaussianDistribution.mode); TD3's is
    ``mu(obs)`` (Actor.forward). A flatten extractor of a 2-D batch is the identity.
    """
    modules: list[torch.nn.Module]
    if isinstance(policy, ActorCriticPolicy):
        if not isinstance(policy.action_dist, DiagGaussianDistribution):
            return None
        extractor = policy.pi_features_extractor
        modules = [*policy.mlp_extractor.policy_net, policy.action_net]
    elif isinstance(policy, TD3Policy):
        extractor = policy.actor.features_extractor
        modules = list(policy.actor.mu)
    else:
        return None
    if type(extractor) is not FlattenExtractor or len(policy.observation_space.shape or ()) != 1:
        return None
    return _layers(modules)


class BatchedPolicy:
    """A loaded model's deterministic actions for a batch of (unnormalised) observations.

    ``policy(obs)`` with `obs` of shape ``(n, *observation_shape)`` returns the actions, shape
    ``(n, *action_shape)``: row i is ``loaded.act(obs[i])`` bit for bit (normalisation, the
    policy's deterministic action, SB3's clipping or unscaling of a squashed action). It skips
    ``predict``'s per-call checks and conversions: the policy is put in eval mode once, and each
    call is one normalisation, one tensor and one forward pass for the whole batch; an MLP
    policy on flat observations (PPO's Gaussian actor, TD3's) runs as a chain of plain torch
    functions, the rest through the policy's ``_predict``.

    Before first use it compares itself with ``loaded.act`` on probe observations; where any bit
    differs, :attr:`exact` is False and every call goes through ``loaded.act`` row by row.
    """

    def __init__(self, loaded: LoadedModel) -> None:
        self.loaded = loaded
        model: BaseAlgorithm = loaded.model
        self._policy = _row_exact_copy(model.policy)
        self._chain = _deterministic_chain(self._policy)
        space = model.action_space
        self._box = space if isinstance(space, spaces.Box) else None
        self._action_shape: tuple[int, ...] = tuple(space.shape or ())
        self.exact = self._matches_predict()

    @property
    def plain(self) -> bool:
        """Whether the forward pass is a chain of plain torch functions (PPO's Gaussian actor and
        TD3's on flat observations), not the policy's ``_predict``."""
        return self._chain is not None

    def _forward(self, obs: np.ndarray) -> np.ndarray:
        norm = self.loaded.norm
        x = obs if norm is None else norm.normalize_obs(obs)
        # predict's own conversion: a float32 tensor (SB3's preprocess_obs of a Box: .float()).
        tensor = torch.as_tensor(np.asarray(x)).float()
        with torch.inference_mode():  # no autograd state at all (predict: no_grad; same bits)
            if self._chain is not None:
                for layer in self._chain:
                    tensor = layer(tensor)
                actions = tensor
            else:
                actions = self._policy._predict(tensor, deterministic=True)
        out = actions.numpy().reshape((-1, *self._action_shape))
        if self._box is not None:
            # BasePolicy.predict: unscale a squashed (tanh) action, clip any other.
            if self._policy.squash_output:
                out = self._policy.unscale_action(out)
            else:
                out = np.clip(out, self._box.low, self._box.high)
        return out

    def _rows(self, obs: np.ndarray) -> np.ndarray:
        return np.stack([self.loaded.act(row) for row in obs])

    def _matches_predict(self) -> bool:
        space = self.loaded.model.observation_space
        rng = np.random.default_rng(0)
        z = rng.standard_normal((_PROBE_ROWS, *tuple(space.shape or ())))
        norm = self.loaded.norm
        # Probe observations around the data the model saw: its normalisation's range if any.
        obs = z if norm is None else norm.obs_mean + z * np.sqrt(norm.obs_var)
        if isinstance(space, spaces.Box):
            obs = np.clip(obs, space.low, space.high)
        obs = obs.astype(space.dtype if space.dtype is not None else np.float32)
        expected = self._rows(obs)
        got = [self._forward(obs[:n]) for n in (1, 2, 5, _PROBE_ROWS)]
        return all(np.array_equal(g.view(np.uint8), expected[: len(g)].view(np.uint8)) for g in got)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self._forward(obs) if self.exact else self._rows(obs)
