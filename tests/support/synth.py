"""Synthetic sensor data for the firmware tests: an independent numpy model of the unit.

Frame: device x forward, y left, z up; world north-west-up. The device-to-world rotation is
R = Rz(-heading) Ry(pitch) Rx(roll) (heading clockwise from north). The accelerometer reports
specific force (R^T (0, 0, g) at rest), the magnetometer R^T B_world + hard iron. The reference
heading is computed by vector algebra (east = B x up, north = up x east), not by the firmware's
Euler formulas, so it is an independent check. Imported by the other tests/test_firmware_*.py.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from protocol.scales import ACCEL_G_PER_COUNT, GYRO_DPS_PER_COUNT, MAG_UT_PER_COUNT

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int16]

FIELD_UT = 50.0
INCLINATION_DEG = 70.0
COUNTS_PER_G = 1.0 / ACCEL_G_PER_COUNT


def rotation(heading_deg: float, roll_deg: float, pitch_deg: float) -> FloatArray:
    """Device-to-world rotation R = Rz(-heading) Ry(pitch) Rx(roll) (world NWU)."""
    y, p, r = (math.radians(v) for v in (-heading_deg, pitch_deg, roll_deg))
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    return rz @ ry @ rx


def world_field_ut(
    field_ut: float = FIELD_UT, inclination_deg: float = INCLINATION_DEG
) -> FloatArray:
    inc = math.radians(inclination_deg)
    return np.array([field_ut * math.cos(inc), 0.0, -field_ut * math.sin(inc)])


def sense(
    rotations: FloatArray,
    *,
    hard_iron_ut: FloatArray | None = None,
    soft_iron: FloatArray | None = None,
    noise_ut: float = 0.0,
    field_ut: float = FIELD_UT,
    inclination_deg: float = INCLINATION_DEG,
    linear_accel_g: FloatArray | None = None,
    rng: np.random.Generator | None = None,
) -> tuple[IntArray, IntArray]:
    """(N, 3, 3) rotations -> (mag counts, accel counts), each (N, 3) int16.

    Magnetometer: Br = W R^T B + V + noise; accelerometer: R^T (up + linear acceleration) in g.
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    bw = world_field_ut(field_ut, inclination_deg)
    b_dev = np.einsum("nji,j->ni", rotations, bw)
    if soft_iron is not None:
        b_dev = b_dev @ np.asarray(soft_iron).T
    if hard_iron_ut is not None:
        b_dev = b_dev + np.asarray(hard_iron_ut)
    if noise_ut > 0:
        b_dev = b_dev + rng.normal(0.0, noise_ut, b_dev.shape)
    up = np.array([0.0, 0.0, 1.0])
    f_world = np.broadcast_to(up, (len(rotations), 3)).copy()
    if linear_accel_g is not None:
        f_world = f_world + linear_accel_g
    a_dev = np.einsum("nji,nj->ni", rotations, f_world)
    mag = np.clip(np.round(b_dev / MAG_UT_PER_COUNT), -32768, 32767).astype(np.int16)
    accel = np.clip(np.round(a_dev * COUNTS_PER_G), -8192, 8191).astype(np.int16)
    return mag, accel


def gyro_counts(rates_radps: FloatArray) -> IntArray:
    """Body rates rad/s (N, 3) -> gyro counts."""
    return np.round(np.degrees(rates_radps) / GYRO_DPS_PER_COUNT).astype(np.int16)


def reference_heading_deg(mag: npt.ArrayLike, accel: npt.ArrayLike) -> FloatArray:
    """Heading of the x axis from calibrated field and specific force, by vector algebra."""
    mag = np.asarray(mag, dtype=np.float64)
    accel = np.asarray(accel, dtype=np.float64)
    up = accel / np.linalg.norm(accel, axis=1, keepdims=True)
    east = np.cross(mag, up)
    east /= np.linalg.norm(east, axis=1, keepdims=True)
    north = np.cross(up, east)
    return np.degrees(np.arctan2(east[:, 0], north[:, 0])) % 360.0


def reference_tilt_deg(accel: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Roll and pitch of the thesis's eqs. 4 and 6 (our frame), from specific force."""
    roll = np.arctan2(accel[:, 1], accel[:, 2])
    pitch = np.arctan2(-accel[:, 0], accel[:, 1] * np.sin(roll) + accel[:, 2] * np.cos(roll))
    return np.degrees(roll), np.degrees(pitch)


def angle_error_deg(a: npt.ArrayLike, b: npt.ArrayLike) -> FloatArray:
    """Signed smallest difference a - b in degrees, in [-180, 180)."""
    return np.asarray((np.asarray(a, dtype=np.float64) - np.asarray(b) + 180.0) % 360.0 - 180.0)


def random_rotations(n: int, rng: np.random.Generator) -> FloatArray:
    """n rotations uniform on SO(3) (from random unit quaternions)."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


def tumble(duration_s: float, rate_hz: int, rng: np.random.Generator) -> FloatArray:
    """A smooth tumbling motion (random slowly varying body rates) covering the sphere."""
    n = int(duration_s * rate_hz)
    dt = 1.0 / rate_hz
    rates = np.cumsum(rng.normal(0.0, 0.15, (n, 3)), axis=0)
    rates = 2.5 * rates / np.maximum(1.0, np.abs(rates).max(axis=0))  # up to ~2.5 rad/s
    out = np.empty((n, 3, 3))
    r = np.eye(3)
    for i in range(n):
        w = rates[i] * dt
        angle = float(np.linalg.norm(w))
        if angle > 0:
            k = w / angle
            kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
            r = r @ (np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx)
        out[i] = r
    return out
