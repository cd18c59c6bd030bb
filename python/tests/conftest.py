from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def manhattan():
    """The 1000-pose graph that ships in the repository's datasets/."""
    return REPO / "datasets" / "manhattan1000.g2o"
