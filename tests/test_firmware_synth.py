"""The synthetic sensor model used by the firmware tests is itself consistent."""

from __future__ import annotations

import numpy as np

from tests.support.synth import (
    COUNTS_PER_G,
    FIELD_UT,
    MAG_UT_PER_COUNT,
    angle_error_deg,
    random_rotations,
    reference_heading_deg,
    rotation,
    sense,
)


def test_synthetic_model_is_consistent() -> None:
    """The helper itself: orthonormal rotations, |a| = 1 g, |B| = 50 uT, heading of x east = 90."""
    rng = np.random.default_rng(1)
    rots = random_rotations(200, rng)
    assert np.allclose(np.einsum("nij,nkj->nik", rots, rots), np.eye(3), atol=1e-9)
    mag, accel = sense(rots)
    assert np.allclose(np.linalg.norm(accel, axis=1), COUNTS_PER_G, rtol=2e-3)
    assert np.allclose(np.linalg.norm(mag, axis=1) * MAG_UT_PER_COUNT, FIELD_UT, rtol=2e-3)
    east = rotation(90.0, 0.0, 0.0)
    assert np.allclose(east @ [1, 0, 0], [0, -1, 0], atol=1e-12)  # x points east (-west)
    m, a = sense(east[None])
    assert abs(angle_error_deg(reference_heading_deg(m * 1.0, a * 1.0), 90.0)[0]) < 0.5
