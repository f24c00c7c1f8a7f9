"""``bodylink view``: the daemon's scene in a web browser (viser), live from its Zenoh keys or from a
recording. A client of the public protocol only: what it draws, an AR headset can draw.

- :mod:`apps.view.scene`: the scene of one state message (pure);
- :mod:`apps.view.draw`: that scene as viser nodes;
- :mod:`apps.view.live`: the Zenoh client, newest message per key at display rate;
- :mod:`apps.view.player`: a recording and its timeline's clock;
- :mod:`apps.view.server`, :mod:`apps.view.controls`, :mod:`apps.view.timeline`: the page;
- :mod:`apps.view.cli`: the command.
"""
