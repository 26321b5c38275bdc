"""HR-APR in Python: which absolute pose regressor predictions to trust, numpy in, numpy out.

Positions are camera centres in world coordinates (``[N, 3]``); quaternions are ``w x y z`` of
the camera-to-world rotation (``[N, 4]``). File errors raise :class:`HraprError` with hrapr's
message (file, line, field); a bad argument raises :class:`ValueError` naming it.

>>> import numpy as np, hrapr
>>> db = hrapr.FeatureDb.build(np.zeros((1, 3)), np.array([[1.0, 0, 0, 0]]), np.ones((1, 4), np.float32))
>>> db.score(np.zeros((1, 3)), np.ones((1, 4), np.float32), dth=0.2).tolist()
[1.0]
"""

from ._hrapr import (
    FeatureDb,
    HraprError,
    __version__,
    evaluate,
    formats,
    read_confidence,
    read_poses,
    read_similarity,
    write_poses,
    write_similarity,
)
from .client import Client, ServiceError

__all__ = [
    "Client",
    "FeatureDb",
    "HraprError",
    "__version__",
    "evaluate",
    "formats",
    "read_confidence",
    "read_poses",
    "read_similarity",
    "ServiceError",
    "write_poses",
    "write_similarity",
]
