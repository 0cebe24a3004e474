"""Shared fixtures.  Randomness is always seeded locally (np.random.default_rng(seed)).

Everything a test reads lies in the repository: the real images of the corner tests are
in ``tests/data/external`` (with their licences and sources), never in a folder beside it.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"
EXTERNAL = DATA / "external"


@pytest.fixture
def rng():
    import numpy as np
    return np.random.default_rng(7)


def hil_env(var: str) -> str | None:
    """The real device a hardware-in-the-loop test may use, or None."""
    return os.environ.get(var) or None


# -- leaked resources --------------------------------------------------------------------------
# A socket or file dropped unclosed inside a reference cycle warns (ResourceWarning) only when
# the garbage collector finds it, in whichever later test that happens: the warning then
# names an innocent test (issue 14: test_plc_map's hypothesis test was charged with two
# sockets).  Collecting after every test makes the test that dropped it
# fail, with the object named; a module's fixtures are checked when the module ends.
def _fail_on_leaks(where: str, everything: bool = False) -> None:
    """Collect the garbage and fail naming ``where`` when it held a resource unclosed.

    After each collection the survivors are frozen (:func:`gc.freeze`): the next test's
    collection looks only at what was allocated since, a few ms instead of a pass over the
    whole heap of a process that has imported the controller, the vision stack and asyncua
    (about 0.1 s a test, a minute over the suite).  Something allocated before a test and
    dropped during it is found by the module's check (``everything``: unfreeze, collect all).
    """
    import gc
    import sys
    import warnings
    leaks: list[str] = []
    old = sys.unraisablehook

    def hook(u):
        if isinstance(u.exc_value, ResourceWarning):
            leaks.append(str(u.exc_value))
        else:
            old(u)
    sys.unraisablehook = hook
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", ResourceWarning)   # the finalizer's warning, raised
            if everything:
                gc.unfreeze()
            gc.collect()
    finally:
        sys.unraisablehook = old
        gc.freeze()
    if leaks:
        pytest.fail(f"{where} left {len(leaks)} resource(s) unclosed: " + "; ".join(leaks),
                    pytrace=False)


@pytest.fixture(autouse=True)
def _no_leak_in_this_test(request):
    yield
    _fail_on_leaks(request.node.nodeid)


@pytest.fixture(autouse=True, scope="module")
def _no_leak_in_this_modules_fixtures(request):
    yield
    _fail_on_leaks(f"the fixtures of {request.node.nodeid}", everything=True)


# -- the UR controller emulator: one way to start it -----------------------------------------
@pytest.fixture(scope="module")
def ur_emulator_options() -> dict:
    """Keyword arguments of :class:`mocks.ur_emulator.UrEmulatorProcess` for the module's
    :func:`ur_emulator` (a test module overrides this fixture to set them)."""
    return {}


@pytest.fixture(scope="module")
def ur_emulator(ur_emulator_options):
    """One UR emulator process (real RTDE / dashboard / script ports on a free loopback
    address) shared by the tests of a module."""
    from mocks.ur_emulator import UrEmulatorProcess
    with UrEmulatorProcess(**ur_emulator_options) as emu:
        yield emu


@pytest.fixture
def start_ur_emulator():
    """Factory for a test's own emulator (one it may break): ``start_ur_emulator(**options)``
    returns a started :class:`~mocks.ur_emulator.UrEmulatorProcess`; all are stopped after
    the test."""
    from mocks.ur_emulator import UrEmulatorProcess
    started = []

    def start(**options):
        emu = UrEmulatorProcess(**options).start()
        started.append(emu)
        return emu
    yield start
    for emu in reversed(started):
        emu.stop()


#: marker -> (the variable that runs its tests, why they are skipped otherwise)
OPT_IN = {"bench": ("CELLCTL_BENCH", "a timing measurement: run by benchmarks/ (CELLCTL_BENCH=1)"),
          "long": ("CELLCTL_LONG", "a long end-to-end run: CELLCTL_LONG=1 runs it")}


def pytest_collection_modifyitems(config, items):
    """Tests marked ``bench`` time things: they run only under a benchmark that sets
    CELLCTL_BENCH=1 (tests check correctness; timings live in benchmarks/).  Tests
    marked ``long`` run with CELLCTL_LONG=1 (the default suite keeps to ~10 minutes)."""
    for mark, (var, why) in OPT_IN.items():
        if os.environ.get(var) == "1":
            continue
        skip = pytest.mark.skip(reason=why)
        for item in items:
            if mark in item.keywords:
                item.add_marker(skip)
