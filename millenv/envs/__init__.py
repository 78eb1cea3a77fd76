"""Gymnasium environments (thin adapters over millenv.sim)."""


def register_envs() -> None:
    """Register millenv's environments with Gymnasium (idempotent)."""
