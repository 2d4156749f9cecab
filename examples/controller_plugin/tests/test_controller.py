"""The example's own test, as a plug-in author writes one: the testbed's interface checks
(``testbed.check_controller``: every rule the run enforces, named when broken).

    pytest examples/controller_plugin/tests
"""

from sav_plugin_example.controller import make

from testbed import check_controller


def test_it_keeps_the_interface():
    assert "own state" in check_controller(make)
