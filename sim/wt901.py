"""Simulated WT901C485: the register image of its manual (``sim.manuals``, WITREG names and
codes, not ``drivers.wt901``), its write protection, and the physics of what an attitude
sensor reports.

Modelling choices (docs/devices.md, "WitMotion WT901C485", says what is known):

* A write while locked (no KEY = 0xB588 within the last ``unlock_window_s``, default 10 s [C])
  is acknowledged with the normal FC06 echo but not stored. What the real sensor does is [U];
  echoing is the choice that keeps a driver that expects echoes from timing out, and the
  official SDKs never look at write replies anyway.
* SAVE = 0x0000 copies the configuration registers to flash; SAVE = 0x00FF reboots.
* CALSW = 1 (accelerometer calibration) removes the accelerometer bias, CALSW = 4 makes the
  current heading yaw 0; the other codes (2 and 7 magnetometer calibrations, 3 height reset,
  8 angle reference) are stored and otherwise not modelled.
  BAUD and IICADDR take effect at the next boot (``power_cycle()`` or SAVE = 0x00FF), from
  flash ([I]; ``comm_apply="immediate"`` models the sibling WTVB01 manual instead).
* FC10 is answered with exception 01 (no WIT SDK uses it, [U]).
* ``echo_writes=False`` models a sensor that stores FC06 writes without answering them (the
  C SDK never waits for an echo, [U]).
* Physics: Euler angles are intrinsic Z-Y-X (yaw, then pitch, then roll), the usual
  aerospace convention [I]; the quaternion (w, x, y, z) is the same rotation. The
  accelerometer measures specific force f = R^T (a - g) in g, so a level sensor at rest
  reads (0, 0, +1) with the world z axis up.
"""
from __future__ import annotations

import math

from typing import Literal, Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from seabench.controllers.kinematics import rotation_matrix
from seabench.drivers import rtu
from seabench.drivers.rtu import LineSettings, Request

from .manuals import (WIT_BAUD, WIT_BAUD_CODES, WIT_CALSW, WIT_CALSW_ANGLE_Z,
                      WIT_CALSW_GYRO_ACC, WIT_CALSW_MODES, WIT_DATA, WIT_DEFAULT_UNIT,
                      WIT_FACTORY_LINE, WIT_IICADDR, WIT_KEY, WIT_KEY_UNLOCK, WIT_REGISTER_FILE,
                      WIT_SAVE, WIT_SAVE_PARAM, WIT_SAVE_SWRST, WIT_SETTINGS,
                      WIT_UNLOCK_WINDOW_S, WIT_VERSION)
from .twin import ILLEGAL_FUNCTION, Twin

G0_M_S2 = 9.80665
_COMM = (WIT_BAUD, WIT_IICADDR)
_BAUD_CODE = {baud: code for code, baud in WIT_BAUD_CODES.items()}
#: the data registers each poll writes, in order
_ACC = tuple(WIT_DATA[f"a{axis}"] for axis in "xyz")
_GYRO = tuple(WIT_DATA[f"g{axis}"] for axis in "xyz")
_ANGLES_TEMP = tuple(WIT_DATA[name] for name in ("roll", "pitch", "yaw", "temp"))
_QUATERNION = tuple(WIT_DATA[f"q{i}"] for i in range(4))
_Q0 = WIT_DATA["q0"].address


def _wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


def _zyx_quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, ...]:
    """(x, y, z, w) of R = Rz(yaw) Ry(pitch) Rx(roll), with the very arithmetic of scipy's
    ``Rotation.from_euler("ZYX", [yaw, pitch, roll])`` (intrinsic: (qZ qY) qX, each product
    p q = (p_w q + q_w p + p x q, p_w q_w - p.q)), so the results are the same to the bit;
    scipy's Rotation costs ~50 us a call, and the sensor's pose changes at every poll."""
    sz, wz = math.sin(yaw / 2.0), math.cos(yaw / 2.0)
    sy, wy = math.sin(pitch / 2.0), math.cos(pitch / 2.0)
    sx, wx = math.sin(roll / 2.0), math.cos(roll / 2.0)
    x, y, z, w = 0.0, 0.0, sz, wz
    for qx, qy, qw in ((0.0, sy, wy), (sx, 0.0, wx)):    # times (0, sy, 0, wy), (sx, 0, 0, wx)
        qz = 0.0
        x, y, z, w = (w * qx + qw * x + (y * qz - z * qy), w * qy + qw * y + (z * qx - x * qz),
                      w * qz + qw * z + (x * qy - y * qx), w * qw - x * qx - y * qy - z * qz)
    return x, y, z, w


def _zyx_quaternion_deg(roll: float, pitch: float, yaw: float) -> tuple[float, ...]:
    """(w, x, y, z) from degrees, canonical (w >= 0; at w = 0 the first non-zero component
    positive), as ``Rotation.from_euler("ZYX", ..., degrees=True).as_quat(canonical=True,
    scalar_first=True)`` gives it."""
    k = math.pi / 180.0
    x, y, z, w = _zyx_quaternion(roll * k, pitch * k, yaw * k)
    q = (w, x, y, z)
    for c in q:
        if c != 0.0:
            return q if c > 0.0 else tuple(-c for c in q)
    return q


class Wt901Twin(Twin):
    kind = "wt901c485"

    def __init__(self, unit: int = WIT_DEFAULT_UNIT, *, commissioned: bool = False,
                 name: str = "", noise_angle_deg: float = 0.01, noise_acc_g: float = 0.002,
                 noise_gyro_dps: float = 0.05, seed: int = 0,
                 unlock_window_s: float = WIT_UNLOCK_WINDOW_S,
                 comm_apply: Literal["reboot", "immediate"] = "reboot", version: int = 0x1234,
                 echo_writes: bool = True):
        super().__init__(unit, name=name, line=None if commissioned else WIT_FACTORY_LINE)
        for a in range(WIT_REGISTER_FILE):
            self.holding[a] = 0
        self.writable.update((*WIT_SETTINGS, WIT_SAVE, WIT_KEY))
        self.holding[WIT_BAUD] = _BAUD_CODE[WIT_FACTORY_LINE.baudrate]
        self.holding[WIT_IICADDR] = unit
        self.holding[WIT_VERSION] = version
        self.flash = {a: self.holding[a] for a in WIT_SETTINGS}
        self._booted_baud = self.flash[WIT_BAUD]
        self.noise_angle_deg, self.noise_acc_g, self.noise_gyro_dps = (
            noise_angle_deg, noise_acc_g, noise_gyro_dps)
        self.rng = np.random.default_rng(seed)
        self.unlock_window_s = unlock_window_s
        self.comm_apply = comm_apply
        self.echo_writes = echo_writes   # False: writes are served but never answered [U]
        self.clock_s = 0.0
        self._unlocked_at: float | None = None
        self.ignored_writes = 0
        #: what the last CALSW write asked for, by the code table (WIT_CALSW_MODES)
        self.calsw_mode = WIT_CALSW_MODES[0]
        self.reboots = 0
        self._reboot_pending = False
        # physics state (truth)
        self.rotation = Rotation.identity()
        self.omega_body_rad_s = np.zeros(3)
        self.lin_acc_body_g = np.zeros(3)
        self.temperature_c = 25.0
        self.acc_bias_g = np.zeros(3)      # removed by an accelerometer calibration
        self.yaw_offset_deg = 0.0          # set by "reset heading"
        self.publish()

    # -- physics ------------------------------------------------------------------------
    def set_pose(self, roll_deg: float, pitch_deg: float, yaw_deg: float, *,
                 gyro_dps: Sequence[float] = (0, 0, 0),
                 lin_acc_g: Sequence[float] = (0, 0, 0)) -> None:
        """Attitude in degrees, plus body-frame angular rate (deg/s) and body-frame linear
        acceleration without gravity (g). Gravity is added by the accelerometer model."""
        self.rotation = Rotation.from_euler("ZYX", [yaw_deg, pitch_deg, roll_deg], degrees=True)
        self.omega_body_rad_s = np.radians(np.asarray(gyro_dps, float))
        self.lin_acc_body_g = np.asarray(lin_acc_g, float)
        self.publish()

    def set_motion(self, rpy_rad: Sequence[float], omega_rad_s: Sequence[float],
                   acc_m_s2_world: Sequence[float], *, omega_in_body: bool = False) -> None:
        """Platform motion in world terms: attitude (roll, pitch, yaw) in rad, angular
        velocity in rad/s (world frame unless ``omega_in_body``) and linear acceleration of
        the sensor in m/s^2 in the world frame (z up, gravity not included)."""
        self._apply_motion(rpy_rad, omega_rad_s, acc_m_s2_world, omega_in_body=omega_in_body)
        self.publish()

    @property
    def rotation(self) -> Rotation:
        """The sensor's true attitude (body -> world)."""
        if self._rotation is None:      # a poll kept only the matrix and its angles
            roll, pitch, yaw = self._rpy_rad
            self._rotation = Rotation.from_euler("ZYX", [yaw, pitch, roll])
        return self._rotation

    @rotation.setter
    def rotation(self, rot: Rotation) -> None:
        # a poll needs the matrix and the Euler angles: computed once per change of attitude
        self._rotation = rot
        self._matrix = rot.as_matrix()
        self._euler_zyx_deg = rot.as_euler("ZYX", degrees=True)

    def _apply_motion(self, rpy_rad: Sequence[float], omega_rad_s: Sequence[float],
                      acc_m_s2_world: Sequence[float], *, omega_in_body: bool = False) -> None:
        roll, pitch, yaw = (float(a) for a in rpy_rad)
        if abs(pitch) < 0.5 * math.pi:
            # the Euler angles are the ones given (yaw wrapped): no round trip through scipy,
            # whose Rotation is built only if someone asks for it (``rotation``)
            self._rotation, self._rpy_rad = None, (roll, pitch, yaw)
            self._matrix = rotation_matrix(roll, pitch, yaw)
            self._euler_zyx_deg = np.degrees([math.remainder(yaw, 2 * math.pi), pitch, roll])
        else:
            self.rotation = Rotation.from_euler("ZYX", [yaw, pitch, roll])
        to_body = self._matrix.T
        omega = np.asarray(omega_rad_s, float)
        self.omega_body_rad_s = omega if omega_in_body else to_body @ omega
        self.lin_acc_body_g = to_body @ np.asarray(acc_m_s2_world, float) / G0_M_S2

    def specific_force_g(self) -> np.ndarray:
        """What an ideal accelerometer reads: R^T (a - g) with g = (0, 0, -1) g."""
        return self.lin_acc_body_g + self._matrix[2]   # R^T e_z is R's last row

    def attitude_deg(self) -> tuple[float, float, float]:
        """True (roll, pitch, yaw) in degrees, yaw relative to the heading reference."""
        yaw, pitch, roll = self._euler_zyx_deg
        return float(roll), float(pitch), _wrap_deg(float(yaw) - self.yaw_offset_deg)

    def publish(self, with_quaternion: bool = True) -> None:
        """Write one noisy, quantised sample into the data registers (the quaternion only when
        ``with_quaternion``: it costs as much as the rest and most polls do not read it)."""
        # (one draw of the nine standard normals the three noises take, in their order: the
        # same numbers as three normal() calls; plain floats from there)
        z = self.rng.standard_normal(9).tolist()
        s_angle, s_acc, s_gyro = self.noise_angle_deg, self.noise_acc_g, self.noise_gyro_dps
        roll, pitch, yaw = (v + s_angle * e for v, e in zip(self.attitude_deg(), z))
        roll, yaw = _wrap_deg(roll), _wrap_deg(yaw)
        acc = [f + b + s_acc * e for f, b, e in zip(self.specific_force_g().tolist(),
                                                    self.acc_bias_g.tolist(), z[3:6])]
        gyro = [math.degrees(w) + s_gyro * e for w, e in zip(self.omega_body_rad_s.tolist(),
                                                             z[6:])]
        for reg_a, reg_g, a, g in zip(_ACC, _GYRO, acc, gyro):
            self.set(reg_a, a)
            self.set(reg_g, g)
        for reg, value in zip(_ANGLES_TEMP, (roll, pitch, yaw, self.temperature_c)):
            self.set(reg, value)
        if with_quaternion:
            quat = _zyx_quaternion_deg(float(roll), float(pitch), float(yaw))
            for reg, value in zip(_QUATERNION, quat):
                self.set(reg, value)

    # -- protocol -----------------------------------------------------------------------
    @property
    def unlocked(self) -> bool:
        return (self._unlocked_at is not None
                and self.clock_s - self._unlocked_at <= self.unlock_window_s)

    def step(self, dt: float) -> None:
        self.clock_s += dt

    #: optional ``() -> (rpy_rad, omega_rad_s, acc_m_s2_world)``: the plant's motion, asked for
    #: only when the sensor is polled (computing it every physics step would be wasted work)
    motion_source = None

    def on_read(self, function: int, address: int, count: int) -> int | None:
        if self.motion_source is not None:
            self._apply_motion(*self.motion_source())
        # fresh noise on every poll, as from a sensor sampling continuously
        self.publish(with_quaternion=address <= _Q0 + 3 and address + count > _Q0)
        return None

    def handle(self, req: Request) -> bytes | None:
        if req.function == rtu.WRITE_MULTIPLE:
            self.requests += 1
            return None if req.unit == 0 else rtu.encode_exception(self.unit, req.function,
                                                                     ILLEGAL_FUNCTION)
        is_key = req.function == rtu.WRITE_SINGLE and req.address == WIT_KEY
        if req.function == rtu.WRITE_SINGLE and not is_key and not self.unlocked:
            self.requests += 1
            self.ignored_writes += 1  # locked: echoed, not stored ([U], module docstring)
            if req.unit == 0 or not self.echo_writes:
                return None
            return rtu.encode_write_response(self.unit, req.function, req.address,
                                             req.values[0])
        reply = super().handle(req)
        if self._reboot_pending:
            self._reboot_pending = False
            self.power_cycle()
        return None if req.function == rtu.WRITE_SINGLE and not self.echo_writes else reply

    def on_write(self, address: int, values: tuple[int, ...]) -> int | None:
        value = values[0]
        if address == WIT_KEY:
            if value == WIT_KEY_UNLOCK:
                self._unlocked_at = self.clock_s
        elif address == WIT_SAVE:
            if value == WIT_SAVE_PARAM:
                self.flash = {a: self.holding[a] for a in WIT_SETTINGS}
            elif value == WIT_SAVE_SWRST:
                self._reboot_pending = True   # after the echo has gone out from the old unit
        elif address == WIT_CALSW:
            self._calibrate(value)
        elif address in _COMM and self.comm_apply == "immediate":
            self._apply_comm(self.holding)
        return None

    def _calibrate(self, code: int) -> None:
        self.calsw_mode = WIT_CALSW_MODES.get(code, f"unknown CALSW code {code}")
        if code == WIT_CALSW_GYRO_ACC:  # assumes the sensor is level and still, as asked
            self.acc_bias_g = np.zeros(3)
        elif code == WIT_CALSW_ANGLE_Z:
            yaw = self._euler_zyx_deg[0]
            self.yaw_offset_deg = float(yaw)
        self.publish()

    def _apply_comm(self, source: dict[int, int]) -> None:
        self.unit = source[WIT_IICADDR]
        code = source[WIT_BAUD]
        if code != self._booted_baud:
            baud = WIT_BAUD_CODES.get(code, WIT_FACTORY_LINE.baudrate)
            self.line = LineSettings(baud, "N", 1)
            self._booted_baud = code

    def power_cycle(self) -> None:
        """Reboot: RAM configuration reloaded from flash, BAUD/IICADDR applied, locked."""
        self.reboots += 1
        self.holding.update(self.flash)
        self.holding[WIT_SAVE] = 0
        self.holding[WIT_KEY] = 0
        self._unlocked_at = None
        self._apply_comm(self.flash)
        self.publish()
