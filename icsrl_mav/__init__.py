"""icsrl-mav: the ICS-RL UAV infiltration model, reproduced and flown over MAVLink."""

from __future__ import annotations

__version__ = "0.1.0"


def _register() -> None:
    from icsrl_mav.env import register_envs

    register_envs()


_register()
