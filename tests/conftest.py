from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

# HYPOTHESIS_PROFILE=ci (set by .ci/run) or nightly; the default is a quick local run
settings.register_profile("dev", max_examples=100, deadline=None)
# mutation testing runs the suite once per mutant: few examples, the same generators
settings.register_profile("mutation", max_examples=10, deadline=None, derandomize=True)
settings.register_profile(
    "ci", max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile(
    "nightly", max_examples=4000, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "dev"))

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture
def shared_data() -> Path:
    if not SHARED.is_dir():
        pytest.skip(f"needs the shared data at {SHARED} (not part of the repository)")
    return SHARED


@pytest.fixture(autouse=True)
def no_leaked_threads():
    before = set(threading.enumerate())
    yield
    leaked = [t for t in threading.enumerate() if t not in before and t.is_alive() and not t.daemon]
    # a library's own threads (zenoh's pyo3 callbacks) may still be finishing just after a
    # session closed, on a loaded machine: give them 5 s in all; one that never ends fails
    deadline = time.monotonic() + 5.0
    for t in leaked:
        t.join(max(deadline - time.monotonic(), 0.0))
    leaked = [t for t in leaked if t.is_alive()]
    assert not leaked, f"test leaked threads: {leaked}"
