"""Shared fixtures: the repo root and the MotionBenchMaker problems in ``<repo>/../shared``."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
MBM_DIR = REPO_ROOT.parent / "shared" / "benchmarks" / "mbm-panda"


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO_ROOT


@pytest.fixture(scope="session")
def mbm_dir() -> Path:
    """``<repo>/../shared/benchmarks/mbm-panda``; skips the test when it is absent."""
    if not MBM_DIR.is_dir():
        pytest.skip(f"MotionBenchMaker problems not found at {MBM_DIR}")
    return MBM_DIR
