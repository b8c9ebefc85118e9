"""``python -m sim_vehicle``."""

from __future__ import annotations

import sys

from sim_vehicle.cli import main

sys.exit(main())
