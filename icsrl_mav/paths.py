"""Where the shipped files live: the source checkout's root and its ``policies/`` folder.

A module of its own so that anything may import it (the method registry, the ensembles' loaders,
the tests) without importing each other: ``methods`` loads the learned methods by name, and they
need ``policies/``.
"""

from __future__ import annotations

from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
"""Where ``policies/`` lives (a source checkout; ``MethodSpec.requires`` paths are relative to it)."""

POLICIES = REPO_ROOT / "policies"
"""The shipped policies: one folder per method (``ddqn``, ``ca``, ``ics``) and the intent model (``intent``)."""
