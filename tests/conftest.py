from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
C3D_DIR = SHARED / "data" / "c3d"


@pytest.fixture
def c3d_dir():
    """The real C3D exports in ../shared/data/c3d/; skip cleanly where absent."""
    if not C3D_DIR.is_dir():
        pytest.skip(f"real C3D files not found at {C3D_DIR}")
    return C3D_DIR
