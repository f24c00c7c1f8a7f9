"""Kinova Gen3 over Kortex as a robot adapter (``robot.adapter.kind: kortex``).

``config`` (the settings), ``kortex_session`` (transports, sessions and the Kortex calls, with the
lazy ``kortex_api`` import), ``kortex_robot`` (the adapter: units, 40 Hz limit, stop on every exit
path, fault reporting). Importing this package does not need Kinova's ``kortex_api`` wheel.
"""
