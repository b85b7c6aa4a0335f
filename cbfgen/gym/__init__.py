"""Gymnasium environments of cbfgen: a scenario with the robots' CBF QP as an action filter.

Importing this package registers ``cbfgen/Influence-v0``::

    import gymnasium, cbfgen.gym
    env = gymnasium.make("cbfgen/Influence-v0", objective="objectives/m1.py", horizon_s=5.0)
    envs = gymnasium.make_vec("cbfgen/Influence-v0", num_envs=8, vectorization_mode="vector_entry_point",
                              objective="objectives/m1.py")

It needs the ``gym`` extra (``pip install 'cbfgen[gym]'``: gymnasium 1.4). See docs/gym.md.
"""
from __future__ import annotations

try:
    import gymnasium
except ImportError as exc:  # pragma: no cover - only without the extra
    raise ImportError("cbfgen.gym needs gymnasium: pip install 'cbfgen[gym]'") from exc

from cbfgen.gym.env import InfluenceEnv, default_reward
from cbfgen.gym.vector import InfluenceVectorEnv

__all__ = ["InfluenceEnv", "InfluenceVectorEnv", "default_reward", "ENV_ID"]

#: The id the environment is registered under.
ENV_ID = "cbfgen/Influence-v0"

if ENV_ID not in gymnasium.registry:
    gymnasium.register(ENV_ID, entry_point="cbfgen.gym.env:InfluenceEnv",
                       vector_entry_point="cbfgen.gym.vector:InfluenceVectorEnv")
