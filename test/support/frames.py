"""The tip's position from one TFMessage (a bag's /tf, the view's tf): the chain of transforms
from the tip up to the root, composed. For tests that compare it with the model's FK."""
from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin


def tip_from_transforms(tf: Any, tip: str = 'tip') -> tuple[str, np.ndarray]:
    """(the root frame the chain ends in, the tip's position in it) of a deserialised TFMessage."""
    edge = {t.child_frame_id: t for t in tf.transforms}
    pose, frame = np.eye(4), tip
    while frame in edge:   # tip -> ... -> the root
        t = edge[frame].transform
        h = np.eye(4)
        h[:3, :3] = pin.Quaternion(t.rotation.w, t.rotation.x, t.rotation.y, t.rotation.z).matrix()
        h[:3, 3] = [t.translation.x, t.translation.y, t.translation.z]
        pose, frame = h @ pose, edge[frame].header.frame_id
    return frame, pose[:3, 3]
