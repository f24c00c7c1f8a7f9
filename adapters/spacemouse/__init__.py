"""3Dconnexion SpaceMouse joystick adapter (``inputs.joystick.kind: spacemouse``).

``config`` holds :class:`SpaceMouseConfig`; ``device`` holds the adapter and its registry factory
``create``. Importing this package needs neither ``pyspacemouse`` nor ``libhidapi``: both are
loaded by ``SpaceMouseSource.open()``.
"""

from adapters.spacemouse.config import SpaceMouseConfig

__all__ = ["SpaceMouseConfig"]
