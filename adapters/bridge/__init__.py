"""Bridge mode: an input adapter in another process (or on another machine), its samples over Zenoh.

- :mod:`apps.bridge.publisher`: :func:`~apps.bridge.publisher.run_bridge`, the bridge
  process (``bodylink bridge body|joystick``): it runs the input adapter of its own config and
  publishes each new sample on ``<prefix>/input/<slot>/<name>`` (``protocol.samples``).
- :mod:`adapters.bridge.subscriber`: the daemon side, ``inputs.body.kind: zenoh`` and
  ``inputs.joystick.kind: zenoh``: a body-pose source and a joystick source fed by that key
  (settings in :mod:`adapters.bridge.config`).

So the Motive PC, the SpaceMouse and the headset need not be on the daemon's machine. Importing
this package needs no Zenoh.
"""
