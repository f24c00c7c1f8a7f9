"""HoloLens 2 head pose as a body-pose source, received over Zenoh from the headset app.

``config`` (the ``kind: hololens`` settings), ``frames`` (Unity left-handed to the right-handed
convention, registration into W), ``subscriber`` (the adapter), ``fake_headset`` (a fake app on
its own Zenoh session). Importing this package needs neither Zenoh nor a headset.
"""
