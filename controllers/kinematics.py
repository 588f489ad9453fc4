"""Stewart-platform kinematics: six legs between two joint circles.

Frames and conventions (SI throughout: m, rad, s):

* Base frame: origin at the centre of the base joint circle, z up, x = surge (forward),
  y = sway (port). Base joints lie in the plane z = 0.
* Top frame: origin at the centre of the top joint circle. At the neutral pose it sits at
  (0, 0, neutral_height_m) with the same axes as the base frame.
* A pose is ``[surge, sway, heave, roll, pitch, yaw]``: the displacement of the top frame from
  neutral (m) and its attitude (rad). The attitude is **extrinsic 'xyz'** in
  ``scipy.spatial.transform.Rotation.from_euler`` terms, i.e. roll about the fixed x axis, then
  pitch about the fixed y axis, then yaw about the fixed z axis: ``R = Rz(yaw) Ry(pitch)
  Rx(roll)`` (the same matrix as intrinsic 'ZYX' with the angles given as yaw, pitch, roll).
* Joints come in pairs on each circle. Base pairs are centred at 0°, 120°, 240°, top pairs at
  60°, 180°, 300°; leg i joins a base joint to the nearer joint of the neighbouring top pair,
  so neighbouring legs cross over in a "V" and the platform is stiff in yaw.

Leg *length* is joint-to-joint; leg *extension* is ``length - leg_min_m`` and must stay in
``[0, leg_stroke_m]``.

Default geometry (``bench.config.PlatformConfig``): base circle 500 mm, top circle 350 mm,
joint pairs ±8°, neutral height 350 mm, 190 mm stroke (the paper's 4120-65-190 cylinders),
leg_min 398.2 mm so the neutral legs (493.2 mm, 44.8° from vertical) sit at mid-stroke.
Inclined legs turn heave into less leg travel (cos 44.8° ≈ 0.71), which is what lets ±100 mm
heave fit a 190 mm stroke: the worst Table 6 corner, heave +100 mm, takes a leg to 170.3 mm
(79 % of the half stroke, 19.7 mm from the end stop); every ±10° rotation stays under 50 %.
Two DOFs at their full limits together (heave with roll) do not fit, which is why the
pre-flight check runs every sample through the legs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from seabench.drivers.errors import SeabenchError

EULER_SEQ = "xyz"  # extrinsic roll-pitch-yaw; see module docstring


class KinematicsError(SeabenchError, ValueError):
    """A geometry is inconsistent, or forward kinematics did not converge."""


def _circle(radius_m: float, centres_deg: np.ndarray, half_angle_rad: float, order: tuple) -> np.ndarray:
    c = np.deg2rad(centres_deg)
    ang = np.stack([c - half_angle_rad, c + half_angle_rad], axis=1).ravel()[list(order)]
    return np.stack([radius_m * np.cos(ang), radius_m * np.sin(ang), np.zeros(6)], axis=1)


@dataclass(frozen=True, eq=False)
class PlatformGeometry:
    """Joint positions and leg limits of a 6-6 Stewart platform, in SI units.

    ``base_joints_m`` are in the base frame, ``top_joints_m`` in the top frame; both (6, 3).
    Build one with :meth:`from_circles` or :meth:`from_config`.
    """

    base_joints_m: np.ndarray
    top_joints_m: np.ndarray
    neutral_height_m: float
    leg_min_m: float
    leg_stroke_m: float
    leg_speed_max_m_s: float

    def __post_init__(self) -> None:
        for name in ("base_joints_m", "top_joints_m"):
            a = np.array(getattr(self, name), dtype=float)
            if a.shape != (6, 3):
                raise KinematicsError(f"{name} must have shape (6, 3), got {a.shape}")
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        for name in ("neutral_height_m", "leg_min_m", "leg_stroke_m", "leg_speed_max_m_s"):
            if not getattr(self, name) > 0:
                raise KinematicsError(f"{name} must be > 0, got {getattr(self, name)}")
        ext = self.neutral_lengths_m - self.leg_min_m
        if np.any(ext < 0) or np.any(ext > self.leg_stroke_m):
            raise KinematicsError(
                f"neutral leg extension {ext.min() * 1e3:.1f}..{ext.max() * 1e3:.1f} mm is outside "
                f"the stroke 0..{self.leg_stroke_m * 1e3:.1f} mm: change neutral_height or leg_min")

    @classmethod
    def from_circles(cls, *, base_radius_m: float, top_radius_m: float, base_half_angle_rad: float,
                     top_half_angle_rad: float, neutral_height_m: float, leg_min_m: float,
                     leg_stroke_m: float, leg_speed_max_m_s: float) -> "PlatformGeometry":
        """Paired joints on two circles (see module docstring). Raises KinematicsError."""
        # base joint order: pair k gives (c_k - a, c_k + a); top joints are re-ordered so that
        # base joint c_k + a meets top joint d_k - a and base c_k - a meets d_(k-1) + a.
        base = _circle(base_radius_m, np.array([0.0, 120.0, 240.0]), base_half_angle_rad,
                       (0, 1, 2, 3, 4, 5))
        top = _circle(top_radius_m, np.array([60.0, 180.0, 300.0]), top_half_angle_rad,
                      (5, 0, 1, 2, 3, 4))
        return cls(base, top, neutral_height_m, leg_min_m, leg_stroke_m, leg_speed_max_m_s)

    @classmethod
    def from_config(cls, platform_config: Any) -> "PlatformGeometry":
        """From any object with bench.config.PlatformConfig's ``*_mm`` / ``*_deg`` fields."""
        c = platform_config
        return cls.from_circles(
            base_radius_m=c.base_radius_mm * 1e-3, top_radius_m=c.top_radius_mm * 1e-3,
            base_half_angle_rad=np.deg2rad(c.base_half_angle_deg),
            top_half_angle_rad=np.deg2rad(c.top_half_angle_deg),
            neutral_height_m=c.neutral_height_mm * 1e-3, leg_min_m=c.leg_min_mm * 1e-3,
            leg_stroke_m=c.leg_stroke_mm * 1e-3, leg_speed_max_m_s=c.leg_speed_max_mm_s * 1e-3)

    @cached_property
    def joint_pairs(self) -> tuple[tuple[tuple[float, ...], tuple[float, ...]], ...]:
        """Per leg (top joint in the top frame, base joint), as floats (``pose_legs``)."""
        return tuple((tuple(t), tuple(b)) for t, b in zip(self.top_joints_m.tolist(),
                                                           self.base_joints_m.tolist()))

    @property
    def neutral_lengths_m(self) -> np.ndarray:
        top = self.top_joints_m + np.array([0.0, 0.0, self.neutral_height_m])
        return np.linalg.norm(top - self.base_joints_m, axis=1)


def rotation_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (top or body frame -> base frame), angles in rad: what
    ``Rotation.from_euler("xyz", [roll, pitch, yaw]).as_matrix()`` gives, to rounding, at a
    tenth of its cost (scipy's Rotation takes ~40 us a call; the loop's forward kinematics,
    the plant and the attitude sensor twin need one at every step or poll)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def _rotation_matrices(angles: np.ndarray) -> np.ndarray:
    """``rotation_matrix`` of each row (roll, pitch, yaw) of ``angles`` (N, 3): (N, 3, 3)."""
    c, s = np.cos(angles), np.sin(angles)
    cr, cp, cy = c.T
    sr, sp, sy = s.T
    return np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr,
                     sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr,
                     -sp, cp * sr, cp * cr], axis=1).reshape(len(angles), 3, 3)


def _legs(geom: PlatformGeometry, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Leg vectors (N, 6, 3) base joint -> top joint and rotated top joints r = R p (N, 6, 3)."""
    rot = _rotation_matrices(pose[:, 3:])  # (N, 3, 3)
    r = np.matmul(rot, geom.top_joints_m.T).transpose(0, 2, 1)
    origin = pose[:, :3] + np.array([0.0, 0.0, geom.neutral_height_m])
    return origin[:, None, :] + r - geom.base_joints_m[None], r


def _as_poses(pose: Any) -> tuple[np.ndarray, bool]:
    p = np.asarray(pose, dtype=float)
    if p.shape[-1:] != (6,) or p.ndim > 2:
        raise ValueError(f"pose must have shape (6,) or (N, 6), got {p.shape}")
    return np.atleast_2d(p), p.ndim == 1


def inverse_kinematics(geom: PlatformGeometry, pose: Any) -> np.ndarray:
    """Leg lengths (m) for pose(s) ``[x, y, z, roll, pitch, yaw]`` (m, rad).

    ``pose`` is (6,) or (N, 6); returns (6,) or (N, 6). Raises ValueError on a bad shape.
    """
    p, single = _as_poses(pose)
    lengths = np.linalg.norm(_legs(geom, p)[0], axis=2)
    return lengths[0] if single else lengths


def _euler_rate_matrix(angles: np.ndarray) -> np.ndarray:
    """E (N, 3, 3) with omega = E @ [roll_dot, pitch_dot, yaw_dot], omega in the base frame.

    For R = Rz(yaw) Ry(pitch) Rx(roll): omega = Rz Ry e_x roll_dot + Rz e_y pitch_dot + e_z yaw_dot.
    """
    th, ps = angles[:, 1], angles[:, 2]
    cth, sth, cps, sps = np.cos(th), np.sin(th), np.cos(ps), np.sin(ps)
    e = np.zeros((len(angles), 3, 3))
    e[:, 0, 0], e[:, 1, 0], e[:, 2, 0] = cps * cth, sps * cth, -sth
    e[:, 0, 1], e[:, 1, 1] = -sps, cps
    e[:, 2, 2] = 1.0
    return e


def euler_rate_matrix(pitch: float, yaw: float) -> np.ndarray:
    """``_euler_rate_matrix`` of one attitude (3, 3), from floats (no small-array overhead)."""
    cth, sth, cps, sps = math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    return np.array([[cps * cth, -sps, 0.0], [sps * cth, cps, 0.0], [-sth, 0.0, 1.0]])


_NEXT, _PREV = np.array([1, 2, 0]), np.array([2, 0, 1])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # np.cross is several times slower on many small vectors
    return a[..., _NEXT] * b[..., _PREV] - a[..., _PREV] * b[..., _NEXT]


def _legs_and_lengths(geom: PlatformGeometry,
                      p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(leg vectors (N, 6, 3), leg lengths (N, 6), rotated top joints (N, 6, 3)) of poses
    ``p`` (N, 6). (The plant's and the loop's one pose per step take ``pose_legs``.)"""
    legs, r = _legs(geom, p)
    return legs, np.sqrt(np.einsum("nij,nij->ni", legs, legs)), r


def _jacobian_at(legs: np.ndarray, lengths: np.ndarray, r: np.ndarray,
                 p: np.ndarray) -> np.ndarray:
    """The Jacobian (N, 6, 6) from ``_legs_and_lengths`` of poses ``p`` (see ``jacobian``)."""
    u = legs / lengths[..., None]
    jac = np.empty(legs.shape[:2] + (6,))
    jac[..., :3] = u
    np.matmul(_cross(r, u), _euler_rate_matrix(p[:, 3:]), out=jac[..., 3:])
    return jac


def _lengths_and_jacobian(geom: PlatformGeometry, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(leg lengths (N, 6), Jacobians (N, 6, 6)) of poses ``p`` (N, 6)."""
    legs, lengths, r = _legs_and_lengths(geom, p)
    return lengths, _jacobian_at(legs, lengths, r, p)


def jacobian(geom: PlatformGeometry, pose: Any) -> np.ndarray:
    """Analytic d(leg lengths)/d(pose): (6, 6) or (N, 6, 6); columns in pose order.

    Row i is ``[u_i, (r_i x u_i) @ E]`` with u_i the unit leg vector, r_i the rotated top joint
    and E the Euler-rate matrix: a leg lengthens by the top joint's velocity along the leg.
    """
    p, single = _as_poses(pose)
    jac = _lengths_and_jacobian(geom, p)[1]
    return jac[0] if single else jac


def leg_state(geom: PlatformGeometry, pose: Any, pose_rate: Any) -> tuple[np.ndarray, np.ndarray]:
    """(leg lengths (m), leg speeds (m/s)) for pose(s) and pose rates ``[v (m/s), Euler rates
    (rad/s)]``, both (6,) or (N, 6): one pass for what the pre-flight check needs."""
    p, single = _as_poses(pose)
    q, _ = _as_poses(pose_rate)
    legs, r = _legs(geom, p)
    lengths = np.sqrt(np.sum(legs * legs, axis=2))
    omega = np.sum(_euler_rate_matrix(p[:, 3:]) * q[:, None, 3:], axis=2)  # (N, 3), base frame
    # each leg lengthens at its top joint's velocity (v + omega x r) along the leg: J @ q
    joint_velocity = q[:, None, :3] + _cross(np.broadcast_to(omega[:, None, :], r.shape), r)
    speeds = np.sum(legs * joint_velocity, axis=2) / lengths
    return (lengths[0], speeds[0]) if single else (lengths, speeds)


def leg_velocity(geom: PlatformGeometry, pose: Any, pose_rate: Any) -> np.ndarray:
    """Leg speeds (m/s) for pose(s) and pose rates ``[v (m/s), Euler rates (rad/s)]``."""
    return leg_state(geom, pose, pose_rate)[1]


def leg_extension(geom: PlatformGeometry, lengths: Any) -> np.ndarray:
    """Extension (m) beyond the fully retracted length; in [0, leg_stroke_m] when reachable."""
    return np.asarray(lengths, dtype=float) - geom.leg_min_m


def pose_legs(geom: PlatformGeometry, q: list[float],
              rows: bool = True) -> tuple[list[float], list[list[float]] | None]:
    """(leg lengths (m), Jacobian rows or None) of one pose ``q`` (6 floats), on floats: the
    same quantities as ``_legs_and_lengths`` and ``_jacobian_at`` (to rounding), for the loop's
    and the plant's one pose per step, where numpy's per-call cost is the whole cost."""
    x, y, z, roll, pitch, yaw = q
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    r00, r01, r02 = cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr
    r10, r11, r12 = sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr
    r20, r21, r22 = -sp, cp * sr, cp * cr
    # the Euler-rate matrix E's first two columns (its third is e_z)
    e00, e10, e20, e01, e11 = cy * cp, sy * cp, -sp, -sy, cy
    z += geom.neutral_height_m
    lengths: list[float] = []
    jac: list[list[float]] | None = [] if rows else None
    sqrt = math.sqrt
    for (tx, ty, tz), (bx, by, bz) in geom.joint_pairs:
        rx = r00 * tx + r01 * ty + r02 * tz
        ry = r10 * tx + r11 * ty + r12 * tz
        rz = r20 * tx + r21 * ty + r22 * tz
        lx, ly, lz = rx + (x - bx), ry + (y - by), rz + (z - bz)
        length = sqrt(lx * lx + ly * ly + lz * lz)
        lengths.append(length)
        if jac is not None:
            ux, uy, uz = lx / length, ly / length, lz / length
            # a leg lengthens by its top joint's velocity along it: [u, (r x u) @ E]
            cx, cy_, cz = ry * uz - rz * uy, rz * ux - rx * uz, rx * uy - ry * ux
            jac.append([ux, uy, uz, cx * e00 + cy_ * e10 + cz * e20, cx * e01 + cy_ * e11, cz])
    return lengths, jac


def _forward_one(geom: PlatformGeometry, target: list[float], q: list[float], tol: float,
                 max_iter: int) -> list[float]:
    """``forward_kinematics`` of one pose, on floats (``pose_legs``; LAPACK for the step)."""
    for _ in range(max_iter):
        now = pose_legs(geom, q, rows=False)[0]
        residual = [a - b for a, b in zip(now, target)]
        if max(map(abs, residual)) < tol:   # (the Jacobian only when another step follows)
            return q
        try:
            step = np.linalg.solve(np.array(pose_legs(geom, q)[1]), residual).tolist()
        except np.linalg.LinAlgError as err:
            raise KinematicsError("forward kinematics: singular Jacobian (pose at a "
                                  "singularity or leg lengths unreachable)") from err
        q = [a - d for a, d in zip(q, step)]
    worst = max(abs(a - b) for a, b in zip(pose_legs(geom, q, rows=False)[0], target))
    raise KinematicsError(f"forward kinematics did not converge in {max_iter} iterations "
                          f"(worst leg residual {worst * 1e6:.3g} µm)")


def forward_kinematics(geom: PlatformGeometry, lengths: Any, seed_pose: Any = None,
                       tol: float = 1e-10, max_iter: int = 20) -> np.ndarray:
    """Pose(s) whose leg lengths are ``lengths`` (m), by Newton iteration from ``seed_pose``.

    Seed with the last known pose (default: neutral); lengths (6,) or (N, 6). Stops when every
    leg residual is below ``tol`` (m). Raises KinematicsError if it does not converge in
    ``max_iter`` steps or meets a singular Jacobian.
    """
    target, single = _as_poses(lengths)
    if single:
        seed = np.zeros(6) if seed_pose is None else np.asarray(seed_pose, dtype=float)
        if seed.shape != (6,):
            seed = np.broadcast_to(np.atleast_2d(seed), target.shape)[0]
        return np.array(_forward_one(geom, target[0].tolist(), seed.tolist(), tol, max_iter))
    q = np.zeros_like(target) if seed_pose is None else np.array(
        np.broadcast_to(np.atleast_2d(np.asarray(seed_pose, dtype=float)), target.shape))
    for _ in range(max_iter):
        legs, now, r = _legs_and_lengths(geom, q)
        residual = now - target
        if np.max(np.abs(residual)) < tol:   # (the Jacobian only when another step follows)
            return q[0] if single else q
        try:
            q = q - np.linalg.solve(_jacobian_at(legs, now, r, q),
                                    residual[..., None])[..., 0]
        except np.linalg.LinAlgError as err:
            raise KinematicsError("forward kinematics: singular Jacobian (pose at a "
                                  "singularity or leg lengths unreachable)") from err
    worst = np.max(np.abs(inverse_kinematics(geom, q) - target))
    raise KinematicsError(f"forward kinematics did not converge in {max_iter} iterations "
                          f"(worst leg residual {worst * 1e6:.3g} µm)")
