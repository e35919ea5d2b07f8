"""A PX4-like MAVLink 2 vehicle process for testing the ground station over loopback UDP.

Run ``sitl-mock --help`` (or ``python -m sitl_mock``). Tests use
:func:`sitl_mock.launcher.running_mock` or the ``sitl_mock`` pytest fixture. The plant is the
paper's model from :mod:`controller.model`; frame conversions are :mod:`controller.frames`.
"""
