"""The guard of tests/conftest.py: garbage that holds an unclosed socket fails the test
that dropped it; and the leak of that kind found in sim://plc stays fixed."""

from __future__ import annotations

import socket

import pytest

from tests.conftest import _fail_on_leaks


def test_an_unclosed_socket_in_a_reference_cycle_fails_with_the_socket_named():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    cycle = {"socket": s}
    cycle["self"] = cycle
    del s, cycle
    with pytest.raises(pytest.fail.Exception, match=r"left 1 resource\(s\) unclosed: unclosed "
                                                    r"<socket\.socket .*127\.0\.0\.1"):
        _fail_on_leaks("this test")


def test_a_socket_kept_across_a_check_then_dropped_is_found_by_the_modules_check():
    # each check freezes what survives it (a fast next check); the module's check at its
    # end (everything=True) looks at the whole heap again, so a resource a module fixture
    # made and dropped unclosed is still named
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    cycle = {"socket": s}
    cycle["self"] = cycle
    del s
    _fail_on_leaks("this test")              # still referenced: survives, frozen
    del cycle
    with pytest.raises(pytest.fail.Exception, match=r"the module left 1 resource\(s\) unclosed"):
        _fail_on_leaks("the module", everything=True)


def test_a_sim_plc_link_closed_and_opened_again_leaves_no_socket_behind():
    # the leak first found in sim://plc (issue 14): a link that replaced its client without
    # closing it.  sim://plc is now the production ModbusTcpLink on the simulated cell's
    # emulator (mocks/sim_plc.py), whose port does not change under it; what stays to
    # check is that closing and opening it again closes the old socket
    from controller.config import load_config
    from controller.devices.registry import create_device
    from mocks.sim_cell import SimCell
    with SimCell(load_config(), kinds=("plc",)) as sim:
        link = create_device("plc", sim.cfg["plc"]["url"])
        try:
            link.open()
            link.read_plc_block()
            old = link._client
            link.close()
            assert old.socket is None
            link.open()
            assert link._client is not old
            link.read_plc_block()
        finally:
            link.close()
    _fail_on_leaks("this test")
