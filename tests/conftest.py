"""Test-wide settings: deterministic algorithms and a fixed thread count (DESIGN.md, Tests)."""
import pytest

from thesislib.utils import default_threads, set_deterministic


@pytest.fixture(autouse=True, scope="session")
def _deterministic_torch():
    set_deterministic(True, threads=default_threads())
    yield
