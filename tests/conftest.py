"""Shared pytest set-up: the drjit backend first, synthetic rigs importable, fixtures.

``rig.backend`` must be imported before drjit / mitsuba (it picks a working
libLLVM), so it is imported here, before any test module runs.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

import rig.backend  # noqa: F401  (must precede drjit)

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent
if str(TESTS) not in sys.path:
    sys.path.insert(0, str(TESTS))

ICT_ASSET = REPO / "scenes" / "assets" / "ict_face" / "ict_face.usdc"


@pytest.fixture(scope="session")
def full_stage():
    """The feature-rich synthetic rig (see tests/synthetic_rigs.py). Do not modify it."""
    from synthetic_rigs import full_rig_stage

    return full_rig_stage()


@pytest.fixture(scope="session")
def full_rig(full_stage):
    from rig.rig import Rig

    return Rig.from_usd(full_stage)


@pytest.fixture(scope="session")
def ict_asset():
    """Path of the ICT face asset, or skip (it is produced by rig/ict/importer.py)."""
    if not ICT_ASSET.exists():
        pytest.skip(f"ICT asset not built yet ({ICT_ASSET.relative_to(REPO)}; see rig/ict/importer.py)")
    return ICT_ASSET
