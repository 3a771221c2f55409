"""MuJoCo locomotion adapters: components read from the ``info`` keys gymnasium's envs report.

Registered whether or not ``mujoco`` is installed (``make`` then fails in ``gymnasium.make`` with
gymnasium's own ``DependencyNotInstalled`` message). Keys, from gymnasium's ``*_v5.py``
``_get_rew``:

==============  ====================================================  ===================
env             components (``info`` key)                             terminates
==============  ====================================================  ===================
Hopper-v5       forward, ctrl, survive                                when unhealthy
Walker2d-v5     forward, ctrl, survive                                when unhealthy
HalfCheetah-v5  forward, ctrl                                         never
Swimmer-v5      forward, ctrl                                         never
Ant-v5          forward, ctrl, contact, survive                       when unhealthy
Humanoid-v5     forward, ctrl, contact, survive                       when unhealthy
==============  ====================================================  ===================

``forward`` is ``reward_forward``, ``ctrl`` ``reward_ctrl`` (minus the control cost),
``contact`` ``reward_contact`` and ``survive`` ``reward_survive``. These tasks terminate only when
the body is unhealthy (fallen), so every termination is a failure; they have no failure
*component* (the lost ``survive`` reward is what a fall costs). Rate components, padded for failed
episodes: ``ctrl`` and ``contact``.

The ``-v4`` versions whose ``info`` matches their reward (HalfCheetah-v4: ``reward_run``;
Swimmer-v4: ``reward_fwd``; Humanoid-v4: ``reward_linvel``, ``reward_quadctrl``, ``reward_alive``;
Ant-v4 with its default ``use_contact_forces=False``) are registered too. Hopper-v4 and
Walker2d-v4 report no reward terms and have no adapter. Every step checks that the components add
up to the reward (a ``RuntimeError`` otherwise, for example Ant-v4 with ``use_contact_forces=True``,
whose ``info["reward_ctrl"]`` then holds the contact cost).
"""

from __future__ import annotations

from workers.envs.registry import EnvAdapter, register_adapter

__all__ = ["MUJOCO_INFO_KEYS"]

_V5_BASE = {"forward": "reward_forward", "ctrl": "reward_ctrl"}
_V5_HEALTHY = {**_V5_BASE, "survive": "reward_survive"}
_V5_CONTACT = {**_V5_BASE, "contact": "reward_contact", "survive": "reward_survive"}

# env id -> (component -> info key, terminates when unhealthy)
MUJOCO_INFO_KEYS: dict[str, tuple[dict[str, str], bool]] = {
    "Hopper-v5": (_V5_HEALTHY, True),
    "Walker2d-v5": (_V5_HEALTHY, True),
    "HalfCheetah-v5": (_V5_BASE, False),
    "Swimmer-v5": (_V5_BASE, False),
    "Ant-v5": (_V5_CONTACT, True),
    "Humanoid-v5": (_V5_CONTACT, True),
    "HalfCheetah-v4": ({"forward": "reward_run", "ctrl": "reward_ctrl"}, False),
    "Swimmer-v4": ({"forward": "reward_fwd", "ctrl": "reward_ctrl"}, False),
    "Ant-v4": (_V5_HEALTHY, True),
    "Humanoid-v4": (
        {"forward": "reward_linvel", "ctrl": "reward_quadctrl", "survive": "reward_alive"},
        True,
    ),
}

_RATE = frozenset({"ctrl", "contact"})

for _env_id, (_keys, _unhealthy) in MUJOCO_INFO_KEYS.items():
    register_adapter(
        _env_id,
        EnvAdapter.from_info_keys(
            _keys,
            rate_components=_RATE & set(_keys),
            failure_on_termination=_unhealthy,
        ),
    )
