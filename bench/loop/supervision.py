"""Drive supervision, a part of the runtime (``Runtime`` inherits it): alarms found, polled and
cleared, every drive zeroed and switched off, comm watchdogs disarmed, and the devices that
lost their settings (a power cycle, a re-zeroed encoder) found and commissioned again.

Split out of ``bench.loop.runtime`` so each reads at one sitting; the methods use the
runtime's state (``self.drives``, ``self.devices``, ``self.safety``, ...) as before.
"""
from __future__ import annotations

import asyncio
import logging
import time
from typing import Any

import numpy as np

from seabench.controllers import kinematics as kin
from seabench.drivers.asd_b2 import AsdB2, CommissioningError, alarm_meaning
from seabench.drivers.errors import EXCEPTION_NAMES, DeviceError, DeviceRejected, SeabenchError

from seabench.bench.loop.devices import connect_device

log = logging.getLogger("seabench.bench.loop.runtime")

#: a device whose re-commissioning failed (silent, unplugged) is tried again after this
COMMISSION_RETRY_S = 0.5
#: a Reset reads and clears each drive's alarm up to this many times, a cycle apart, when its
#: bus loses the replies (each attempt with the link's own retries)
RESET_TRIES = 3
#: a re-commissioned leg reading further than this from its last trusted position lost its
#: PUU origin (an incremental encoder re-zeroes at power-up)
ORIGIN_TOLERANCE_MM = 2.0
#: decoded feedback beyond this multiple of the cylinder's maximum speed is not physics but a
#: drive whose monitors (P0-17..P0-21) or position origin are not what the bench set up
SANITY_SPEED_FACTOR = 1.5
MAX_LOAD_PCT = 300.0
#: a leg's reading further than this from where its speed readings put it is a jump (mm,
#: beyond the trapezoid's own error bound; see ``Runtime._jumped``)
JUMP_TOLERANCE_MM = 5.0
#: a drive's alarm poll waits for a cycle with time for it at most this many cycles in a row
MAX_ALARM_DEFERRALS = 3


class DriveSupervision:
    """The runtime's drive supervision (a mixin of ``Runtime``)."""

    async def clear_drive_alarms(self) -> list[str]:
        """Read every commissioned drive's alarm, run ``reset_alarm()`` on each that has one,
        and report each by name, AL code and meaning: cleared, or persisting. Drives of one
        bus in turn, buses at once; the link serialises these with the cycle's transactions.
        A drive being re-commissioned is left to that (its alarm is read there)."""
        lines: list[str] = []

        async def clear(name: str, drv: AsdB2) -> None:
            if not drv.commissioned:    # reset is not a fix for it: say so, Enable waits
                why = ("being re-commissioned (it or its bus not answering yet)"
                       if name in self._commissioning else
                       "not commissioned (silent, or its bus lost: commissioned again once it "
                       "answers)")
                lines.append(self._notice(f"{name}: alarm not read nor cleared: {why}; Enable "
                                          f"waits for it", "warning"))
                return
            for attempt in range(RESET_TRIES):
                try:
                    code, _ = await drv.read_alarm()
                    after = (await drv.reset_alarm())[0] if code else 0
                    break
                except ValueError as err:
                    lines.append(self._notice(f"{name}: drive alarm not cleared: {err}", "alarm"))
                    return
                except DeviceError as err:
                    # a reply lost on a busy bus (the link has retried already): what an
                    # operator would do, press Reset again, a cycle later
                    if attempt + 1 == RESET_TRIES:
                        lines.append(self._notice(f"{name}: drive alarm not cleared "
                                                  f"({RESET_TRIES} attempts): {err}", "alarm"))
                        return
                    await asyncio.sleep(self.period_s)
            self.known_alarm[name] = after
            if after:
                lines.append(self._notice(f"{_alarm_text(name, after)} persists after reset",
                                          "alarm"))
            elif code:
                lines.append(self._notice(f"{_alarm_text(name, code)} cleared by reset"))
        await self._per_drive(clear)
        return lines

    def _report_connect_alarms(self) -> None:
        """An alarm a drive had before this session (AL020 after a crashed one, say): a
        notice per drive, and the bench starts in Fault until a Reset clears them."""
        found = [_alarm_text(n, code) for n, code in self.known_alarm.items() if code]
        for text in found:
            self._notice(f"{text} present at connect", "alarm")
        if found:
            self._fault(", ".join(found) + " present at connect; Reset clears it")

    def _supervise_links(self) -> None:
        """Each cycle: a lost port faults naming the bus and port, and its devices become
        unknown; a device that is not commissioned (link reopened, silent, implausible
        feedback) keeps the bench in Fault and is re-commissioned from a task on the loop,
        while the cycle goes on without writing to it."""
        now = self.now()
        for bus, link in self.devices.links.items():
            if link.lost_at is None:
                self._lost_reported.discard(bus)
            elif bus not in self._lost_reported:
                self._lost_reported.add(bus)
                self._fault(f"bus {bus}: port {link.port} lost")
                for ch in link.channels.values():
                    self.devices.drivers[ch.settings.name].forget_commissioning()
        for name, drv in self.devices.drivers.items():
            if (drv.commissioned or name in self._commissioning
                    or drv.channel.link.lost_at is not None
                    or now < self._commission_retry_at.get(name, 0.0)):
                continue
            self._fault(f"{name}: reconnected, re-commissioning")
            self._commissioning[name] = self._spawn(self._recommission(name, drv),
                                                    f"commission {name}")

    async def _recommission(self, name: str, drv: Any) -> None:
        """Run the device's connect sequence again (it reads its settings back); a drive's
        alarm is then known, a leg's position origin checked. A failure is retried after
        ``COMMISSION_RETRY_S`` (one that is not the project's own is logged with its traceback)."""
        try:
            await connect_device(drv)
            if isinstance(drv, AsdB2):
                await drv.arm_watchdog()     # the loop feeds it from the next cycle on
            if name in self.leg_names and not drv.settings_kept:
                await self._check_origin(self.leg_names.index(name))
        except Exception as err:  # noqa: BLE001 - the bench stays in Fault; retried
            self._commission_retry_at[name] = self.now() + COMMISSION_RETRY_S
            log.log(logging.INFO if isinstance(err, SeabenchError) else logging.ERROR,
                    "%s: re-commissioning failed, retrying in %.1f s: %s", name,
                    COMMISSION_RETRY_S, err, exc_info=not isinstance(err, SeabenchError))
            return
        finally:
            self._commissioning.pop(name, None)
        self._notice(f"{name}: re-commissioned (settings written and read back)")
        if isinstance(drv, AsdB2):
            self.known_alarm[name] = drv.alarm_at_connect
            if drv.alarm_at_connect:
                text = f"{_alarm_text(name, drv.alarm_at_connect)} present at re-commissioning"
                self._notice(text + "; Reset clears it", "alarm")
                self._fault(text + "; Reset clears it")  # latched even after an early Reset

    async def _check_origin(self, i: int) -> None:
        """A drive that was power-cycled counts PUU from where it stood at power-up: carry
        the last trusted position over (the servo was off, the screw holds) and say so."""
        fb = await self.legs[i].read_feedback()
        last = self.pos_mm[i]
        now_mm = fb.position_mm + self.position_offset_mm[i]
        if np.isnan(last) or abs(now_mm - last) <= ORIGIN_TOLERANCE_MM:
            return
        self.position_offset_mm[i] += last - now_mm
        self._notice(f"{self.leg_names[i]}: position origin lost (drive power-cycled?): reads "
                     f"{now_mm:.2f} mm, last trusted {last:.2f} mm; continuing from the last "
                     f"trusted position (home the bench to be sure)", "warning")

    def _pose_disagreement(self) -> str:
        """Why the legs' readings cannot be where the platform stands ('' when they can, or
        when there is nothing to compare: no fresh attitude reading, a leg not read).

        A drive power-cycled while no session ran counts PUU from where its leg stood at
        power-up: its reading is off by that leg's travel, and moving to neutral from it
        drives the leg into its end stop. The attitude sensor sees the top's real roll and
        pitch; the forward kinematics of the readings give another: when they differ by more
        than ``[loop] pose_attitude_tolerance_deg`` (the sensor's mounting and noise are a few
        hundredths of a degree; a leg off by a tenth of its stroke tilts the top by degrees),
        the leg that differs most from the lengths the sensor's attitude implies is named."""
        att = self.sensors.get("attitude")
        if (att is None or att.value is None or att.t_s is None or np.isnan(self.pos_mm).any()
                or self.now() - att.t_s > self.config.loop.stale_sensor_s):
            return ""
        roll, pitch = np.degrees(self.pose_meas[3:5])
        s_roll, s_pitch = att.value.roll_deg, att.value.pitch_deg
        off = max(abs(roll - s_roll), abs(pitch - s_pitch))
        tolerance = self.config.loop.pose_attitude_tolerance_deg
        if off <= tolerance:
            return ""
        seen = self.pose_meas.copy()
        seen[3:5] = np.radians([s_roll, s_pitch])
        expect_mm = (np.atleast_2d(kin.inverse_kinematics(self.geom, seen))[0]
                     - self.geom.leg_min_m) * 1e3
        i = int(np.argmax(np.abs(self.pos_mm - expect_mm)))
        others = np.delete(self.pos_mm, i)
        return (f"the legs' pose (roll {roll:.2f} deg, pitch {pitch:.2f} deg) disagrees with the "
                f"attitude sensor's (roll {s_roll:.2f} deg, pitch {s_pitch:.2f} deg) by "
                f"{off:.1f} deg (at most {tolerance:g}, [loop] pose_attitude_tolerance_deg); "
                f"{self.leg_names[i]}, "
                f"reading {self.pos_mm[i]:.1f} mm (the others {others.min():.1f} to "
                f"{others.max():.1f} mm), is furthest from the lengths that attitude gives: its "
                f"position origin is likely lost (its drive power-cycled with the leg away from "
                f"its power-up position?); restore the origin (home the legs) before enabling")

    def _implausible(self, i: int, fb: Any, t_sample: float) -> str:
        """Why leg ``i``'s decoded feedback cannot be physics ('' when it can)."""
        name, vmax = self.leg_names[i], self.config.platform.leg_speed_max_mm_s
        limit = SANITY_SPEED_FACTOR * vmax
        why = "monitors not as configured (P0-17..P0-21?)"
        if fb.speed_mm_s is not None and abs(fb.speed_mm_s) > limit:
            return (f"{name}: decoded speed {fb.speed_mm_s:.0f} mm/s exceeds "
                    f"{SANITY_SPEED_FACTOR:g} x {vmax:g} mm/s: {why}")
        if fb.load_pct is not None and abs(fb.load_pct) > MAX_LOAD_PCT:
            return f"{name}: decoded load {fb.load_pct:.0f} % exceeds {MAX_LOAD_PCT:g} %: {why}"
        return ""

    def _jumped(self, i: int, fb: Any, t_sample: float) -> bool:
        """Leg ``i``'s position is not where its own speed readings put it since its last
        reading (a drive power-cycled re-zeroes its PUU count, or something hit the leg).

        The drive's speeds at both readings bound the travel between them: the trapezoid of
        the two is off by at most half their difference times the interval, plus
        ``JUMP_TOLERANCE_MM`` for the monitors' filtering. (A bound from the cylinder's top
        speed alone lets a re-zeroed count within 75 mm of zero pass as motion as soon as one
        cycle is late.) Without a speed reading, the top speed bounds it."""
        pos, last = fb.position_mm + self.position_offset_mm[i], self.pos_mm[i]
        dt = t_sample - self.t_sample[i]
        if np.isnan(last) or dt <= 0:
            return False
        limit = SANITY_SPEED_FACTOR * self.config.platform.leg_speed_max_mm_s
        v_then, v_now = self._speed_at_sample[i], getattr(fb, "speed_mm_s", None)
        if abs(pos - last) > limit * dt:
            return True
        if v_now is None or np.isnan(v_then):
            return False
        travel = 0.5 * (v_then + v_now) * dt
        return abs(pos - last - travel) > JUMP_TOLERANCE_MM + 0.5 * abs(v_now - v_then) * dt

    async def _verify(self, i: int) -> None:
        """After a position jump: does the drive still hold this session's settings? If
        not it was power-cycled: fault, and re-commission it; if so the jump is real, and
        the next reading is used (the limit and following-error checks judge it)."""
        name, leg = self.leg_names[i], self.legs[i]
        try:
            await leg.verify()
        except CommissioningError as err:
            self._fault(f"{name}: drive settings lost ({err.detail}): power-cycled? "
                        f"re-commissioning")
            leg.forget_commissioning()
        except DeviceError as err:
            log.info("%s: settings check after a position jump failed: %s", name, err)
        else:
            self._trust_next.add(i)
        finally:
            self._suspect.pop(i, None)

    def _missed(self, name: str, misses: int, err: DeviceError) -> None:
        """A failed transaction with device ``name``, ``misses`` in a row: past
        ``silent_cycles`` a fault. An exception reply says its code and meaning (the device
        answers, it refuses); silence also makes the device unknown (it may come back
        power-cycled)."""
        if misses <= self.config.loop.silent_cycles:
            return
        if isinstance(err, DeviceRejected):
            where = err.where.register_name or f"0x{err.where.register or 0:04X}"
            self._fault(f"{name}: exception {err.code:02d} "
                        f"{EXCEPTION_NAMES.get(err.code, 'unknown exception')} at {where} "
                        f"({misses} replies in a row): {err}")
            return
        self._fault(f"{name} silent for {misses} cycles: {err}")
        self.devices.drivers[name].forget_commissioning()

    async def _per_drive(self, fn) -> None:
        """``await fn(name, drive)`` for every ASD-B2 (legs and load cylinder): the drives of
        one bus in turn, all buses at once."""
        by_bus: dict[str, list[str]] = {}
        for name in self.drives:
            by_bus.setdefault(self.devices.bus_of(name), []).append(name)

        async def run_bus(names: list[str]) -> None:
            for name in names:
                await fn(name, self.drives[name])
        await asyncio.gather(*(run_bus(names) for names in by_bus.values()))

    async def _per_bus(self, fn) -> None:
        """``await fn(i)`` for every leg: the legs of one bus in turn, all buses at once (one
        task per bus, named after ``fn`` and the bus, e.g. ``read legs-a``)."""
        async def run_bus(idx: list[int]) -> None:
            for i in idx:
                await fn(i)

        await asyncio.gather(*(asyncio.create_task(run_bus(idx), name=f"{fn.__name__} {bus}")
                               for bus, idx in self._bus_legs.items()))

    async def _poll_alarm(self, bus: str, idx: list[int]) -> None:
        """Read one drive's alarm register on ``bus``, the drives in turn, after the bus's
        speed commands. It is the least urgent transaction of the cycle (an alarm also
        switches the servo off, which the following-error check sees), so it is put off when
        it would not end, with the next cycle's silence, before the cycle's deadline; but never
        more than ``MAX_ALARM_DEFERRALS`` cycles in a row."""
        i = idx[self._alarm_next[bus] % len(idx)]
        late = asyncio.get_running_loop().time() + self._alarm_poll_s[i] > self._deadline
        if late and self._alarm_deferred[bus] < MAX_ALARM_DEFERRALS:
            self._alarm_deferred[bus] += 1
            self.stats.alarm_polls_deferred += 1
            return
        self._alarm_deferred[bus] = 0
        self._alarm_next[bus] += 1
        name = self.leg_names[i]
        try:
            code, meaning = await self.legs[i].read_alarm()
        except DeviceError:
            return
        if code and code != self.known_alarm.get(name):  # a known one was reported already
            self._fault(f"{name} drive alarm AL{code:03d}: {meaning}")
        self.known_alarm[name] = code

    async def _all_off(self) -> None:
        """Every drive's speed command to zero first (all buses at once), then every servo
        off, the load cylinder's too. A drive that is not commissioned gets no P1-09 (with
        P2-30 lost it would go to EEPROM), but still SON=0 (P4-07 is never saved)."""
        estop = self.last_estop if self.last_estop and \
            self.last_estop["zeroed_monotonic_s"] is None else None

        async def zero(name: str, drive: AsdB2) -> None:
            try:
                if drive.commissioned:
                    await drive.set_speed_mm_s(0.0)
                    if estop is not None:
                        estop["drives_zeroed"] += 1
                        estop["zeroed_after_ms"][name] = round(
                            (time.monotonic() - estop["requested_monotonic_s"]) * 1e3, 2)
            except DeviceError as err:
                log.error("could not zero %s: %s", name, err)

        async def off(name: str, drive: AsdB2) -> None:
            try:
                await drive.servo_off()
            except DeviceError as err:
                log.error("could not switch %s off: %s", name, err)
        await self._per_drive(zero)
        if estop is not None:
            estop["zeroed_monotonic_s"] = time.monotonic()
        await self._per_drive(off)
        self._servo_on = False

    async def _arm_watchdogs(self) -> None:
        """Before the first cycle: P3-04 armed on every commissioned drive (connect leaves it
        disarmed; a bus's drives are commissioned in turn, which can outlast it). A drive
        whose watchdog does not arm faults the bench and is commissioned again (and armed)."""
        async def arm(name: str, drive: AsdB2) -> None:
            try:
                if drive.commissioned:
                    await drive.arm_watchdog()
            except DeviceError as err:
                drive.forget_commissioning()
                self._fault(f"{name}: comm watchdog (P3-04) not armed: {err}")
        await self._per_drive(arm)

    async def _disarm_watchdogs(self) -> None:
        """End of a clean session, servos off: P3-04 = 0 on every commissioned drive, so
        none latches AL020 when the polling stops and the next session finds them clean.
        (After a crash nothing runs: the drives stop on the watchdog, and AL020 waits for the
        next session's Reset.)"""
        async def disarm(name: str, drive: AsdB2) -> None:
            try:
                if drive.commissioned:
                    await drive.disarm_watchdog()
            except DeviceError as err:
                log.error("could not disarm %s's comm watchdog (P3-04): %s", name, err)
        await self._per_drive(disarm)


def _alarm_text(name: str, code: int) -> str:
    """``leg3: drive alarm AL020 (serial communication time out)``."""
    return f"{name}: drive alarm AL{code:03d} ({alarm_meaning(code)})"
