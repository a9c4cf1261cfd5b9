"""Test-wide settings: deterministic algorithms and a fixed thread count (DESIGN.md, Tests)."""
import pytest
import torch

from thesislib.utils import set_deterministic


@pytest.fixture(autouse=True, scope="session")
def _deterministic_torch():
    set_deterministic(True, threads=2)
    yield
