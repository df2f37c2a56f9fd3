"""The rotation module against scipy.spatial.transform.Rotation, and every private scalar copy of it
(the filter's tuple arithmetic, the compiled kernels) against the module, on random inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from atdm_sitl import rotations as rot
from atdm_sitl.autopilot.control import kernel as control_kernel
from atdm_sitl.autopilot.estimation import ekf
from atdm_sitl.autopilot.estimation import kernel as estimation_kernel

N = 300


def _quats(rng: np.random.Generator, n: int = N) -> np.ndarray:
    """Random unit quaternions (w, x, y, z), either sign of w."""
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _scipy(q_wxyz: np.ndarray) -> Rotation:
    return Rotation.from_quat(q_wxyz, scalar_first=True)


def _same_rotation(p: np.ndarray, q: np.ndarray, atol: float = 1e-12) -> None:
    """Quaternions of the same rotation (q and -q are)."""
    p, q = np.asarray(p, dtype=float), np.asarray(q, dtype=float)
    assert min(np.abs(p - q).max(), np.abs(p + q).max()) <= atol


def _half_turns(rng: np.random.Generator, n: int = 40) -> np.ndarray:
    """Rotations by nearly and exactly pi, where Shepperd's method leaves the trace branch."""
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = math.pi - rng.uniform(0.0, 1e-3, n)
    angles[::4] = math.pi
    return Rotation.from_rotvec(axes * angles[:, None]).as_matrix()


def test_matrix_of_a_quaternion_is_scipys_also_unnormalised():
    rng = np.random.default_rng(1)
    for q in _quats(rng):
        np.testing.assert_allclose(rot.to_matrix(q), _scipy(q).as_matrix(), atol=1e-14)
        np.testing.assert_allclose(rot.to_matrix(3.7 * q), _scipy(q).as_matrix(), atol=1e-14)


def test_quaternion_of_a_matrix_is_scipys_with_w_non_negative():
    rng = np.random.default_rng(2)
    mats = np.concatenate([Rotation.random(N, random_state=rng).as_matrix(), _half_turns(rng)])
    for m in mats:
        q = rot.from_matrix(m)
        assert q[0] >= 0.0 and np.linalg.norm(q) == pytest.approx(1.0, abs=1e-15)
        _same_rotation(q, Rotation.from_matrix(m).as_quat(scalar_first=True), atol=1e-12)
        assert rot.from_rows(*m.ravel().tolist()) == tuple(q.tolist())
        np.testing.assert_allclose(rot.to_matrix(q), m, atol=1e-12)


def test_product_conjugate_and_canonical_form():
    rng = np.random.default_rng(3)
    ps, qs = _quats(rng), _quats(rng)
    for p, q in zip(ps, qs):
        pq = rot.multiply(p, q)
        _same_rotation(pq, (_scipy(p) * _scipy(q)).as_quat(scalar_first=True))  # q first, then p
        _same_rotation(rot.conjugate(q), _scipy(q).inv().as_quat(scalar_first=True))
        np.testing.assert_allclose(rot.multiply(q, rot.conjugate(q)), [1.0, 0.0, 0.0, 0.0], atol=1e-15)
        c = rot.canonical(q)
        assert c[0] >= 0.0
        _same_rotation(c, q, atol=0.0)


def test_exp_map_is_scipys_rotation_vector_down_to_tiny_angles():
    rng = np.random.default_rng(4)
    vectors = np.concatenate(
        [
            rng.normal(size=(N, 3)),
            rng.normal(scale=1e-10, size=(20, 3)),
            np.zeros((1, 3)),
        ]
    )
    for v in vectors:
        q = rot.exp_map(v)
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-15)
        _same_rotation(q, Rotation.from_rotvec(v).as_quat(scalar_first=True), atol=1e-15)


def test_shortest_rotation_between_two_vectors():
    rng = np.random.default_rng(5)
    pairs = [tuple(rng.normal(size=(2, 3))) for _ in range(N)]
    a = rng.normal(size=3)
    pairs += [(a, -2.0 * a), (np.array([1.0, 0.0, 0.0]), np.array([-1.0, 0.0, 0.0]))]  # opposite
    for src, dst in pairs:
        q = rot.from_two_vectors(src, dst)
        u, v = src / np.linalg.norm(src), dst / np.linalg.norm(dst)
        np.testing.assert_allclose(_scipy(q).apply(u), v, atol=1e-9)
        angle = math.acos(float(np.clip(u @ v, -1.0, 1.0)))
        assert _scipy(q).magnitude() == pytest.approx(angle, abs=1e-7)


def test_yaw_angle_and_the_level_attitude_of_a_heading():
    rng = np.random.default_rng(6)
    for q in _quats(rng):
        yaw_pitch_roll = _scipy(q).as_euler("ZYX")
        assert rot.yaw_of(q) == pytest.approx(yaw_pitch_roll[0], abs=1e-12)
        p = _quats(rng, 1)[0]
        assert rot.rotation_angle_rad(p, q) == pytest.approx((_scipy(p).inv() * _scipy(q)).magnitude(), abs=1e-7)
    for yaw in rng.uniform(-math.pi, math.pi, 50):
        level = Rotation.from_euler("z", yaw)
        _same_rotation(rot.from_yaw(yaw), level.as_quat(scalar_first=True), atol=1e-15)
        np.testing.assert_allclose(rot.yaw_matrix(yaw), level.as_matrix(), atol=1e-15)


def test_zyx_euler_angles_are_scipys_intrinsic_yaw_pitch_roll():
    rng = np.random.default_rng(7)
    for _ in range(N):
        roll, yaw = rng.uniform(-math.pi, math.pi, 2)
        pitch = rng.uniform(-1.5, 1.5)
        m = rot.matrix_from_euler_zyx(roll, pitch, yaw)
        np.testing.assert_allclose(m, Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix(), atol=1e-14)
        np.testing.assert_allclose(rot.euler_zyx_from_matrix(m), (roll, pitch, yaw), atol=1e-9)


def test_cross_product_helpers():
    rng = np.random.default_rng(8)
    for a, b in rng.normal(size=(N, 2, 3)):
        np.testing.assert_allclose(rot.cross(a, b), np.cross(a, b), atol=1e-15)
        np.testing.assert_allclose(rot.skew(a) @ b, np.cross(a, b), atol=1e-15)
        assert rot.norm(a) == pytest.approx(float(np.linalg.norm(a)), rel=1e-15)


# ---- the private scalar copies ------------------------------------------------------------------


def test_the_filters_tuple_arithmetic_is_the_module():
    rng = np.random.default_rng(9)
    for p, q in zip(_quats(rng), _quats(rng)):
        pt, qt = tuple(p.tolist()), tuple(q.tolist())
        np.testing.assert_allclose(ekf._quat_mul_scalar(pt, qt), rot.multiply(p, q), atol=1e-15)
        raw = tuple((2.5 * q).tolist())
        np.testing.assert_allclose(ekf._quat_normalise_scalar(raw), q, atol=1e-15)
        np.testing.assert_allclose(np.reshape(ekf._quat_rows_scalar(qt), (3, 3)), rot.to_matrix(q), atol=1e-15)


def test_the_compiled_exp_map_is_the_module():
    rng = np.random.default_rng(10)
    vectors = np.concatenate([rng.normal(size=(N, 3)), rng.normal(scale=1e-10, size=(20, 3)), np.zeros((1, 3))])
    for v in vectors:
        np.testing.assert_allclose(estimation_kernel.quat_exp_scalar(*v.tolist()), rot.exp_map(v), atol=1e-15)


def test_the_controllers_compiled_quaternion_kernels_are_the_module():
    rng = np.random.default_rng(11)
    for p, q in zip(_quats(rng), _quats(rng)):
        got = control_kernel._quat_mul_scalar(*p.tolist(), *q.tolist())
        np.testing.assert_allclose(got, rot.multiply(p, q), atol=1e-15)
    units = rng.normal(size=(N, 2, 3))
    units /= np.linalg.norm(units, axis=2, keepdims=True)
    a = units[0, 0]
    cases = [*units, np.array([a, -a]), np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])]
    for src, dst in cases:
        got = control_kernel._from_two_vectors_scalar(*src.tolist(), *dst.tolist())
        np.testing.assert_allclose(got, rot.from_two_vectors(src, dst), atol=1e-12)
