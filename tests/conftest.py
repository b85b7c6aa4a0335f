"""The suite's fixtures: a seeded generator, copies of generated/, and the compile caches.

Compiling an objective (derivation, code generation, gcc) is what most tests pay for, so the
session shares one compile cache: ``cache_dir`` is that cache, and it is also ``$CBFGEN_CACHE``
for the whole session, so that what runs without a ``cache_dir`` (``simulate`` with its
defaults, the command line in a subprocess) shares it too, instead of the user's
``~/.cache/cbfgen``. Its entries are written whole or not at all (cbfgen/output/atomic.py,
cbfgen/build/cache.py: the first complete writer of an entry wins), so the pytest-xdist workers
share one folder. Tests of the cache itself (keys, reloading, damaged entries, killed writers)
take ``private_cache`` instead, an empty folder of their own.

``CBFGEN_TEST_CACHE=<folder>`` keeps the shared cache in that folder across sessions (a warm
rerun); by default it is a fresh folder under pytest's temporary directory.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from support.cli_process import close_zygotes
from support.paths import GENERATED

#: The longest tests (a quiet 2-core machine, 2026-12-20: 5-25 s each, from ``--durations``),
#: started first so that no pytest-xdist worker idles at the end while the other finishes one of
#: them. Order only.
LONGEST_FIRST = (
    "tests/studies/test_studies.py::test_flow_trials_on_the_core_equal_the_recorded_flow_sim_results",
    "tests/build/test_cross_targets.py::test_qp_setup_and_control_equal_the_x86_build",
    "tests/cli/test_crash_safety.py::",
    "tests/authoring/test_properties.py::",
    "tests/cli/test_interrupt.py::",
    "tests/build/test_cross_targets.py::",
    "tests/sim/test_chain_cap.py::",
    "tests/package/test_packaging.py::",
    "tests/build/test_damaged_cache.py::",
    "tests/build/test_c_controller.py::test_c_solver_equals_clarabel",
    "tests/cli/test_cli_simulate.py::test_reproduce_scenarios_writes_the_table",
    "tests/traffic/test_traffic.py::test_the_study_pairs_by_seed_and_does_not_depend_on_the_executor",
    "tests/model/test_model_validation.py::",
    "tests/authoring/test_casadi_nonsmooth.py::",
    "tests/examples/test_examples.py::",
    "tests/studies/test_studies.py::",
)


def pytest_collection_modifyitems(config, items):
    def rank(item) -> int:
        return next((i for i, prefix in enumerate(LONGEST_FIRST) if item.nodeid.startswith(prefix)),
                    len(LONGEST_FIRST))
    items.sort(key=rank)  # stable: the collection order otherwise


@pytest.fixture(scope="session")
def shared_cache(tmp_path_factory) -> Path:
    """The session's compile cache (one folder for every xdist worker of the run)."""
    if os.environ.get("CBFGEN_TEST_CACHE"):
        return Path(os.environ["CBFGEN_TEST_CACHE"])
    base = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):  # gw0, gw1, ...: their basetemps share a parent
        base = base.parent
    return base / "cbfgen-cache"


@pytest.fixture(scope="session", autouse=True)
def _default_cache_is_the_shared_one(shared_cache):
    """``$CBFGEN_CACHE`` is the shared cache for the session (and the subprocesses it starts)."""
    before = os.environ.get("CBFGEN_CACHE")
    os.environ["CBFGEN_CACHE"] = str(shared_cache)
    yield
    if before is None:
        os.environ.pop("CBFGEN_CACHE", None)
    else:
        os.environ["CBFGEN_CACHE"] = before


@pytest.fixture(scope="session", autouse=True)
def _cli_zygotes():
    """The command-line zygotes of tests/support/cli_process.py end with the session."""
    yield
    close_zygotes()


@pytest.fixture
def cache_dir(shared_cache) -> Path:
    """Where a test that does not test the cache compiles: the session's shared cache."""
    return shared_cache


@pytest.fixture
def private_cache(tmp_path) -> Path:
    """An empty compile cache of the test's own, for tests of the cache itself."""
    return tmp_path / "cache"


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261212)


@pytest.fixture
def generated_copy(tmp_path):
    """A copy of generated/ (so building the C there leaves the committed folder clean)."""
    def copy(name: str) -> Path:
        target = tmp_path / name
        shutil.copytree(GENERATED / name, target)
        return target
    return copy
