"""The test kit: what more than one test file needs, once.

- :mod:`kit.realtime`: :func:`~kit.realtime.free_port` and :func:`~kit.realtime.wait_until` (a
  bounded wall-clock wait on a condition, for threads, child processes and Zenoh),
  :func:`~kit.realtime.wait_for_count`, and the relaxed body age limits and watchdog timeout of a
  real-clock daemon in a test that is not about them.
- :mod:`kit.robot_tap`: :class:`~kit.robot_tap.RobotTap`, the recording robot adapter, and
  :func:`~kit.robot_tap.tapping`, which makes a daemon build its robot slot as one.
- :mod:`kit.zenoh_loopback`: hermetic Zenoh session configs on loopback endpoints.
- :mod:`kit.failure_helpers`: the failure-mode rigs (:class:`~kit.failure_helpers.LoopRun`, the
  scripted sources, the real adapters fed in lockstep).
- :mod:`kit.safety_helpers`: scripted sources and input seams, and the output checks.
- :mod:`kit.kortex_standin`, :mod:`kit.spacemouse_fakes`: the lowest layer of the Kortex and HID
  stacks, faked.

The fake clock is the project's own :class:`daemon.clock.SimulatedClock` (hand ``clock.now`` to
anything that wants a ``now_s`` callable); there is no second one here.
"""
