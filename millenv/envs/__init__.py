"""Gymnasium environments (thin adapters over millenv.sim).

Registered ids (``import millenv`` registers them):

* ``millenv/RoboticMilling-v0``: :class:`~millenv.envs.milling_feed.MillingFeedEnv`, pass
  ``drive="traditional" | "dual"`` (default traditional);
* ``millenv/RoboticMilling-Traditional-v0``: the traditional single-motor drives;
* ``millenv/RoboticMilling-DualMotor-v0``: the precision dual-motor drives.

``max_episode_steps`` lets the default 200 mm pass finish at the slowest feed of the default
range with 25 % margin (traditional: 0.5 mm/s, 400 s = 8000 steps of 50 ms; dual: 1 mm/s).
"""

ENTRY_POINT = "millenv.envs.milling_feed:MillingFeedEnv"

ENV_IDS = {
    "millenv/RoboticMilling-v0": ({}, 10_000),
    "millenv/RoboticMilling-Traditional-v0": ({"drive": "traditional"}, 10_000),
    "millenv/RoboticMilling-DualMotor-v0": ({"drive": "dual"}, 5_000),
}


def register_envs() -> None:
    """Register millenv's environments with Gymnasium (idempotent)."""
    import gymnasium

    for env_id, (kwargs, max_steps) in ENV_IDS.items():
        if env_id in gymnasium.registry:
            continue
        gymnasium.register(id=env_id, entry_point=ENTRY_POINT, kwargs=dict(kwargs),
                           max_episode_steps=max_steps)
