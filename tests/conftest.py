import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def clean(tmp_path_factory):
    """The clean simulated flight the fault tests (tests/test_faults_*.py) transform."""
    from fault_flights import clean_flight

    return clean_flight(tmp_path_factory)
