"""companion.geometry's float versions give numpy's versions' numbers, bit for bit."""

import numpy as np

from companion.geometry import quat_from_rotvec, quat_from_rotvec_floats, quat_to_rot, quat_to_rot_floats


def test_float_rotations_equal_the_numpy_ones() -> None:
    rng = np.random.default_rng(4)
    for v in [np.zeros(3), np.array([1e-14, 0.0, -2e-14])] + list(rng.normal(0.0, 0.5, (50, 3))):
        q = quat_from_rotvec(v)
        assert quat_from_rotvec_floats(*v.tolist()) == tuple(q.tolist())
        assert quat_to_rot_floats(q.tolist()) == tuple(quat_to_rot(q).ravel().tolist())
