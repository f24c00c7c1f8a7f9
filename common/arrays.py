"""Array aliases every layer uses: float64 arrays named for what they hold.

``FloatArray`` is any float64 array (joint vectors [rad], [rad/s], Jacobians); ``Vec3``, ``Quat`` and
``Mat3`` (``common.rotations``) say the shape in the name: a 3-vector, an ``xyzw`` quaternion, a 3x3
matrix. ``IntArray`` is an array of indices (``np.intp``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
