"""The simulated bench: every configured bus and device as twins, on one shared clock, with
the plant physics that couples them.

    legs (ASD-B2 twins: speed loop, ball screw, end stops; with ``[sim] plant = "dynamic"``
          their motion comes from sim.plant: PI speed loop, friction, backlash, the top's mass)
      -> platform pose by forward kinematics
        -> the WT901C485 twin (angles, gravity + acceleration, rates)
        -> the lifting-arm twin (base excitation) -> laser twin, strain twin

Physics advances lazily: every bus calls ``world.advance_to(t)`` before serving a request.
"""
from __future__ import annotations

import logging
from typing import Any

import numpy as np

from seabench.controllers import kinematics as kin
from seabench.drivers.rtu import LineSettings

from .asd_b2 import AsdB2Setup, AsdB2Twin
from .bus import SimBus
from .faults import FaultBoard
from .laser import LaserSetup, LaserTwin
from .plant import DynamicLegs, DynamicParams, leg_load, top_wrench
from .strain import StrainSetup, StrainTwin
from .world import World
from .wt901 import Wt901Twin

log = logging.getLogger(__name__)

#: 25 Hz: the arm twin's readings agree to 4 figures between 5 and 40 ms steps
#: (``sim.arm_calibration.bench_readings(arm, dt)``), and every poll carries the plant forward
#: from its last step to the poll's instant (second order: the attitude sensor's pose, the
#: laser's distance and the strains), so a sensor never reads a stale step
PLANT_STEP_S = 0.04
#: The arm integrates in whole multiples of this (the remainder carries over), so that its
#: few distinct step sizes reuse their factorised matrices instead of one per update.
ARM_QUANTUM_S = 1e-3


class PlatformPlant:
    """Couples the leg twins to the pose-dependent twins at a fixed sub-rate."""

    def __init__(self, geom: kin.PlatformGeometry, legs: list[AsdB2Twin],
                 attitude: Wt901Twin | None, arm: Any = None,
                 laser: LaserTwin | None = None, strain: StrainTwin | None = None,
                 load: AsdB2Twin | None = None, dynamic: DynamicParams | None = None):
        self.geom = geom
        #: the legs' dynamics (None: the ideal plant, each twin's own first-order lag)
        self.dynamic = None
        if dynamic is not None and len(legs) == 6:
            self.dynamic = DynamicLegs(dynamic, np.array([tw.mm_per_rev for tw in legs]) * 1e-3)
            self._dyn_due_s = 0.0
            self._syncing = False
            self._rev_out = tuple(tw.travel_mm / tw.mm_per_rev for tw in legs)
            self.dynamic.theta = [rev * 2 * np.pi for rev in self._rev_out]
            #: the drives' command ramp (P1-34/P1-35), the same as the ideal plant's cap
            self._accel_max_rad_s2 = min(tw.accel_max_rpm_s for tw in legs) * (2 * np.pi / 60)
            for tw in legs:
                tw.external_motion = True
                tw.rated_torque_nm = dynamic.rated_torque_nm
                tw.motion_sync = self.sync_legs
        self.legs = legs
        self.attitude = attitude
        self.arm = arm
        self.laser = laser
        self.strain = strain
        self.load = load                  # the load cylinder's drive, pulling the ballast end
        self._load_rest_mm = load.travel_mm if load is not None else 0.0
        self.pose = np.zeros(6)
        self.velocity = np.zeros(6)
        self.acceleration = np.zeros(6)
        self.t_s = 0.0
        self._acc = 0.0
        self._arm_due_s = 0.0
        if attitude is not None:  # the sensor asks for the motion only when it is polled
            attitude.motion_source = self.attitude_motion
        if arm is not None and laser is not None:
            laser.source = lambda: self._arm_now()[0]
        if arm is not None and strain is not None:
            strain.source = lambda: self._arm_now()[1]
        self._update(0.0)

    def attitude_motion(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(roll/pitch/yaw rad, angular velocity rad/s in the base frame, linear acceleration
        m/s^2) of the deck now, for the attitude sensor twin."""
        pose, velocity = self._ahead(self._acc)   # a poll falls anywhere inside the step
        omega = kin.euler_rate_matrix(*pose[4:].tolist()) @ velocity[3:]
        return pose[3:], omega, self.acceleration[:3]

    def _ahead(self, h: float) -> tuple[np.ndarray, np.ndarray]:
        """(pose, velocity) ``h`` s after the last update, to second order."""
        return (self.pose + self.velocity * h + 0.5 * self.acceleration * h * h,
                self.velocity + self.acceleration * h)

    def _arm_now(self) -> tuple[float, dict[str, float]]:
        """The arm's laser reading and strains now, between plant steps: the arm's state runs
        ``_arm_due_s`` behind the plant's last update, which runs ``_acc`` behind now."""
        return self.arm.readings_ahead(self._acc + self._arm_due_s, self._acc)

    def step(self, dt: float) -> None:
        if self.dynamic is not None:    # the legs catch up when looked at (``sync_legs``)
            self._dyn_due_s += dt
        self._acc += dt
        self.t_s += dt
        if self._acc >= PLANT_STEP_S - 1e-12:
            h, self._acc = self._acc, 0.0
            self._update(h)

    def sync_legs(self) -> None:
        """Bring the legs' dynamics up to the world's time in whole steps (``[sim.dynamic]
        step_ms``; the remainder carries over), reading the drives' commands and writing back
        their motion. Lazy, like the drive twins' own integration: a leg twin calls this
        before its state is looked at (a request, the pose update, a test). The legs' inputs
        change only at a drive's write, which settles first, and their steps do not depend on
        how they are cut into calls (``DynamicLegs.advance``), so the result is that of
        stepping them at every world sub-step, with a fraction of the crossings."""
        d = self.dynamic
        if self._syncing:               # a drive_input below settles its twin
            return
        n = int(self._dyn_due_s / d.h + 1e-9)
        if n == 0:
            return
        self._dyn_due_s -= n * d.h
        self._syncing = True
        try:
            # (Python sequences, not arrays, for the six values crossing here)
            on, rpm_cmd, rev = zip(*[tw.drive_input() for tw in self.legs])
            if rev != self._rev_out:    # an end stop or a setter moved a motor: adopt it
                d.adopt(np.array(rev) != np.array(self._rev_out), np.array(rev) * 2 * np.pi)
            d.advance(n, rpm_cmd, on, self._accel_max_rad_s2)
            motion = d.motion()
            self._rev_out = tuple(m[0] for m in motion)
            for tw, m in zip(self.legs, motion):
                tw.drive_output(*m)
        finally:
            self._syncing = False

    def _update(self, h: float) -> None:
        if self.dynamic is not None:
            self.sync_legs()
        if len(self.legs) == 6:
            # One Newton step from the pose predicted by the last velocity and acceleration:
            # the prediction is off by ~jerk*h^3 (micrometres at 40 ms), so the step lands
            # within nanometres; the same Jacobian also turns the leg speeds into the pose
            # velocity.
            q = self._ahead(h)[0]
            lengths, rows = kin.pose_legs(self.geom, q.tolist())
            J = np.array(rows)
            lo = self.geom.leg_min_m
            rhs = [(travel_mm * 1e-3 + (lo - length), speed_mm_s * 1e-3)
                   for (travel_mm, speed_mm_s), length in
                   zip((tw.rod_motion_mm() for tw in self.legs), lengths)]
            if self.dynamic is None:
                dq, vel = np.linalg.solve(J, rhs).T
            else:   # the inverse serves the leg loads too
                j_inv = np.linalg.inv(J)
                dq, vel = (j_inv @ np.array(rhs)).T
            self.pose = q + dq
            if h > 0:
                self.acceleration = (vel - self.velocity) / h
            self.velocity = vel
            if self.dynamic is not None:
                self._load_legs(J, j_inv)
        if self.arm is not None:
            self.arm.set_base(self.pose, self.velocity, self.acceleration)
            if self.load is not None:
                self._couple_load_cylinder()
            self._arm_due_s += h
            n = int(self._arm_due_s / ARM_QUANTUM_S + 1e-9)
            if n > 0:
                self.arm.step(n * ARM_QUANTUM_S)
                self._arm_due_s -= n * ARM_QUANTUM_S

    def _load_legs(self, jacobian: np.ndarray, j_inv: np.ndarray) -> None:
        """The top's mass and the forces on it, mapped to the legs at the pose now."""
        p = self.dynamic.p
        cylinder_n = (self.arm.cylinder_force_n if self.arm is not None and self.load is not None
                      else 0.0)
        wrench = top_wrench(p.top_mass_kg, self.arm, cylinder_n)
        euler_rate = kin.euler_rate_matrix(*self.pose[4:].tolist())
        self.dynamic.set_load(*leg_load(jacobian, euler_rate, p.top_mass_kg,
                                        p.top_inertia_kg_m2, wrench, inverse=j_inv))

    def _couple_load_cylinder(self) -> None:
        """The cylinder pulls the ballast end through its spring link: preload plus the link's
        stiffness times the travel since power-up; the drive carries the same force."""
        p = self.arm.p
        force_n = p.cylinder_preload_n + p.cylinder_link_n_per_mm * (
            self.load.travel_mm - self._load_rest_mm)
        self.arm.set_cylinder_force(force_n)
        self.load.load_force_n = force_n


class SimulatedBench:
    """Twins for every device of a configuration, on one ``World``."""

    def __init__(self, config, *, wire_timing: bool | None = None,
                 commissioned: bool | None = None, seed: int | None = None, arm: Any = None):
        self.config = config
        sim = config.sim
        self.wire_timing = sim.wire_timing if wire_timing is None else wire_timing
        self.commissioned = sim.commissioned if commissioned is None else commissioned
        seed = sim.seed if seed is None else seed
        self.world = World(max_step_s=0.004)
        self.buses: dict[str, SimBus] = {}
        for name, b in config.buses.items():
            line = LineSettings(b.baudrate, b.parity, b.stopbits)
            self.buses[name] = SimBus(name, line, wire_timing=self.wire_timing, world=self.world)
        self.twins: dict[str, Any] = {}
        geom = kin.PlatformGeometry.from_config(config.platform)
        rng = np.random.default_rng(seed)
        # the sensors' noise on its own stream when asked (a sweep's cases vary it apart
        # from the calibration errors); else from the one seed, as before
        noise_rng = rng if sim.noise_seed is None else np.random.default_rng(sim.noise_seed)
        neutral_mm = (np.atleast_2d(kin.inverse_kinematics(geom, np.zeros(6)))[0]
                      - geom.leg_min_m) * 1e3
        for dev in config.devices:
            twin = self._make_twin(dev, noise_rng)
            self.buses[dev.bus].add(twin)
            self.twins[dev.name] = twin
        legs = [self.twins[d.name] for d in config.legs()]
        errors = rng.uniform(-1, 1, len(legs)) * config.sim.leg_speed_error_pct / 100
        for tw, n_mm, err in zip(legs, neutral_mm, errors):
            tw.speed_gain_error = float(err)
            tw.stroke_min_mm = 0.0
            tw.stroke_max_mm = config.platform.leg_stroke_mm
            tw.travel_mm = float(n_mm)  # the platform rests at neutral when powered up
        dynamic = DynamicParams.of(sim.dynamic) if sim.plant == "dynamic" else None
        self.plant = PlatformPlant(geom, legs, self._role("attitude"), arm,
                                   self._role("laser"), self._role("strain"), self._role("load"),
                                   dynamic=dynamic)
        self.world.add(self.plant)
        #: injected faults; timed ones end on the twins' clock (``bench sim serve`` switches
        #: ``faults.clock`` to monotonic time, which is then the world's time too)
        self.faults = FaultBoard(self.buses, self.twins, clock=lambda: self.world.t_s, seed=seed)

    # -- faults from outside (the actions of ``bench sim fault``) -------------------------
    def fault(self, target: str, action: str, **args: Any) -> dict[str, Any]:
        """Inject a fault, e.g. ``fault("leg3", "silent", for_s=2)``, ``fault("leg1",
        "crc-errors", rate=0.5)``, ``fault("leg1", "alarm", alarm="AL006")``,
        ``fault("legs-b", "unplug")``; see ``sim.faults``. Returns ``fault_status()``."""
        return self.faults.apply(target, action, **args)

    def clear(self, target: str = "all") -> None:
        """Remove the injected faults of a device, a bus, or every one."""
        self.faults.clear(target)

    def fault_status(self) -> dict[str, Any]:
        return self.faults.status()

    def _role(self, role: str) -> Any:
        for d in self.config.devices:
            if d.role == role:
                return self.twins[d.name]
        return None

    def _make_twin(self, dev, rng: np.random.Generator) -> Any:
        """The twin of one configured device. Its options reach the twin in the twin's own
        terms (``*Setup.of``): sim never imports the drivers' option classes."""
        seed = int(rng.integers(2**31))
        if dev.kind == "asd-b2":
            return AsdB2Twin(dev.unit, AsdB2Setup.of(dev.options),
                             commissioned=self.commissioned, name=dev.name,
                             speed_tau_s=self.config.sim.drive_speed_tau_s,
                             accel_max_rpm_s=self.config.sim.drive_accel_max_rpm_s)
        if dev.kind == "wt901c485":
            return Wt901Twin(dev.unit, commissioned=self.commissioned, name=dev.name, seed=seed)
        if dev.kind == "laser":
            return LaserTwin(dev.unit, LaserSetup.of(dev.options), name=dev.name, seed=seed)
        return StrainTwin(dev.unit, StrainSetup.of(dev.options), name=dev.name, seed=seed)

    # -- in-process endpoints -----------------------------------------------------------
    def register(self) -> "SimulatedBench":
        for bus in self.buses.values():
            bus.register()
        return self

    def unregister(self) -> None:
        for bus in self.buses.values():
            bus.unregister()

    def __enter__(self) -> "SimulatedBench":
        return self.register()

    def __exit__(self, *exc: object) -> None:
        self.unregister()


def simulated_config(config):
    """The same configuration with every bus on the in-process link ``sim://BUS``."""
    buses = {name: b.model_copy(update={"port": f"sim://{name}"}) for name, b in config.buses.items()}
    out = config.model_copy(update={"buses": buses, "simulated": True})
    out.source, out.sha256 = config.source, config.sha256
    return out
