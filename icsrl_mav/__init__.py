"""icsrl-mav: the ICS-RL UAV infiltration model, reproduced and flown over MAVLink.

Importing the package imports nothing heavy: the gymnasium ids are registered by
``icsrl_mav.env`` (``gymnasium.make("icsrl_mav.env:icsrl/Infiltration-static-v0")`` imports it).
"""

from __future__ import annotations

__version__ = "0.1.0"
