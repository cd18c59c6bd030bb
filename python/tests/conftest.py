import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def manhattan():
    """The 1000-pose graph that ships in the repository's datasets/."""
    return REPO / "datasets" / "manhattan1000.g2o"


def shared_dataset(rel):
    """A public dataset in ../shared/datasets beside the checkout: skipped (visibly, with
    `pytest -rs`) when that folder is absent; a failure when it is present but the file is
    not, or when TETHER_REQUIRE_SHARED_DATASETS is set (as .ci/run sets it)."""
    folder = REPO.parent / "shared" / "datasets"
    path = folder / rel
    if path.is_file():
        return path
    if folder.is_dir() or os.environ.get("TETHER_REQUIRE_SHARED_DATASETS"):
        pytest.fail(f"{path} is absent")
    pytest.skip(f"SKIPPED (shared data absent): {path}")
