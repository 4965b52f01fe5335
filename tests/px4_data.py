"""Where the PX4 SITL reference traces are: ``shared/data/px4-sitl-sih`` of the read-only
``shared/`` folder that sits beside the repository (CI lays a copy beside its clone).
``PX4_SIH_DATA`` overrides."""

from __future__ import annotations

import os
from pathlib import Path

_SUBDIR = Path("data") / "px4-sitl-sih"
_REPO = Path(__file__).resolve().parents[1]


def _find() -> Path:
    if os.environ.get("PX4_SIH_DATA"):
        return Path(os.environ["PX4_SIH_DATA"])
    return _REPO.parent / "shared" / _SUBDIR  # missing: tests fail naming this path


DATA_DIR = _find()
