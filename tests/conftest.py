from pathlib import Path

import pytest

# Real C3D exports (tests/data/c3d/README.md): in the repository, so a clone alone runs every test.
C3D_DIR = Path(__file__).resolve().parent / "data" / "c3d"


@pytest.fixture
def c3d_dir():
    """The real C3D exports in tests/data/c3d/."""
    if not C3D_DIR.is_dir():
        pytest.fail(f"real C3D files not found at {C3D_DIR}: the checkout is incomplete")
    return C3D_DIR
