"""MAVSDK backend: the native 4.x binding (``libcmavsdk``, no ``mavsdk_server``). PX4 and
ArduCopter (what it does differently there: :mod:`~i2s_flight.autopilot.mavsdk_ardupilot`).

Telemetry arrives as ``TelemetryAsync.subscribe_*()`` async generators, each consumed by
one task that closes its generator (and so unsubscribes) in ``finally``. The HEARTBEAT
age and the home position's local coordinates, which the telemetry plugin does not
expose, come from ``MavlinkDirectAsync``.

MAVSDK differences the app should know about:
- ``VelocityBodyYawspeed.yawspeed_deg_s`` is deg/s; our command is rad/s (converted here).
- After the first setpoint MAVSDK resends the last one at 20 Hz by itself, which hides a
  crashed controller from PX4's offboard-loss failsafe: the app needs its own watchdog.
- Every action waits for its COMMAND_ACK inside MAVSDK (0.5 s, 3 retries); we add a
  wall-clock timeout around each and confirm mode changes in the telemetry.
- libcmavsdk prints its own log to stdout (ANSI colours even into a file, its own clock);
  we take it over and log it at DEBUG, as ``MAVSDK <level>: ...``.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Any, TypeVar

import numpy as np
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkConnectionError
from mavsdk.asyncio.autopilot import Autopilot as AutopilotType
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, OffboardError
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from i2s_flight.autopilot import mavsdk_ardupilot as apm
from i2s_flight.autopilot.base import (
    IN_AIR_STATES,
    LANDED_ON_GROUND,
    LANDED_UNKNOWN,
    AutopilotError,
    CommandDenied,
    CommandTimeout,
    ConnectionTimeout,
    NotConnected,
    NotReady,
    RecentTexts,
    StateTimeout,
    Telemetry,
    arm_until_accepted,
    at_takeoff_height,
    check_command,
    ready_check,
    said_since,
    wait_for_state,
)
from i2s_flight.autopilot.mavsdk_convert import mode_name, to_velocity_body_yawspeed
from i2s_flight.autopilot.mavsdk_log import route_native_log
from i2s_flight.autopilot.origin import PositionOrigin
from i2s_flight.autopilot.url import ConnectionUrl, parse_url
from i2s_flight.frame_clock import TickClock, WallClock
from i2s_flight.types import BodyVelocityCommand

log = logging.getLogger(__name__)
# PX4 refuses to arm there (OFFBOARD: no setpoint stream yet; disarmed, PX4 goes back to
# the last mode the user chose, OFFBOARD after a failsafe landing from it).
NOT_ARMABLE_MODES = frozenset({"LAND", "RTL", "OFFBOARD"})
# MAVSDK's names for PX4's "not yet" (TEMPORARILY_REJECTED comes back as COMMAND_DENIED).
ARM_NOT_YET = frozenset({"COMMAND_DENIED", "TEMPORARILY_REJECTED", "BUSY"})

T = TypeVar("T")
PROOF_OF_LIFE_S = 0.3  # MAVSDK streams the first setpoint at 20 Hz; let some reach PX4
MODE_CONFIRM_S = 2.5
COMMAND_TIMEOUT_S = 5.0  # MAVSDK's own retries end well before this


class SigningUnsupported(AutopilotError, ValueError):
    """A signing key given to a backend that cannot sign."""


class MavsdkAutopilot(apm.ArduPilotCommands):
    """The :class:`~i2s_flight.autopilot.base.Autopilot` protocol over MAVSDK 4.x (PX4 or
    ArduCopter, from the autopilot's HEARTBEAT).

    ``component_type``: what MAVSDK identifies as (``GROUND_STATION``: sysid 245, compid 190).
    """

    name = "mavsdk"

    def __init__(
        self,
        url: str | ConnectionUrl,
        *,
        component_type: ComponentType = ComponentType.GROUND_STATION,
        signing: Any = None,
        clock: TickClock | None = None,
    ) -> None:
        if clock is not None and clock.frame_driven:
            # Its proof-of-life stream and MAVSDK's own waits run on the wall: on a frame
            # clock the simulator would wait for frames nobody acknowledges.
            raise ValueError(
                "autopilot backend 'mavsdk': cannot wait on a frame clock (--deterministic); "
                "use autopilot: mavlink"
            )
        self.clock: TickClock = clock if clock is not None else WallClock()
        if signing is not None:
            # MAVSDK 4.1's Python API (Mavsdk, Configuration, the plugins) and libcmavsdk
            # have no MAVLink 2 signing: nothing takes a key, so nothing would be signed.
            raise SigningUnsupported(
                "autopilot backend 'mavsdk': MAVSDK 4.1 cannot sign MAVLink 2 messages (its "
                "API takes no signing key), so a vehicle with signing on would refuse every "
                "command; use `autopilot: mavlink` (pymavlink) with vehicle.signing"
            )
        self.url = parse_url(url)
        self._component_type = component_type
        self._mavsdk: Mavsdk | None = None
        self._system: Any = None
        self._telemetry: TelemetryAsync | None = None
        self._action: ActionAsync | None = None
        self._offboard: OffboardAsync | None = None
        self._direct: MavlinkDirectAsync | None = None
        self._ardupilot = False  # ArduCopter: modes and streams of our own (mavsdk_ardupilot)
        self._tasks: list[asyncio.Task[None]] = []
        self._closed = False
        self._sysid = 0

        self._stamp_s = math.nan
        self._p_local = np.full(3, np.nan)
        self._v_ned = np.full(3, np.nan)
        self._q = np.full(4, np.nan)
        self._yaw = math.nan
        self._armed = False
        self._mode = "UNKNOWN"
        self._landed_state = LANDED_UNKNOWN
        self._in_air = False
        self._health_ok = False
        self._last_text = ""  # the autopilot's last STATUSTEXT, for a refusal's reason
        self._texts = RecentTexts()  # what it said since a command (mode changes)
        self._home_local: np.ndarray | None = None
        self._origin = PositionOrigin()  # home x/y, the ground's z (not home's: it moves)
        self._last_heartbeat = -math.inf
        self._last_position = -math.inf
        self._position_stamp_s = math.nan

    # --- link -----------------------------------------------------------------------
    async def connect(self, timeout_s: float = 10.0) -> None:
        """1. a Mavsdk instance and connection, 2. ``first_autopilot`` (with a timeout:
        discovery can otherwise wait forever), 3. plugins, 4. one task per stream."""
        if self._system is not None:
            return
        if self._closed:
            raise AutopilotError(f"{self.name}: closed; make a new one to reconnect")
        route_native_log()  # before Mavsdk(): it says its version on creation
        cfg = Configuration.create_with_component_type(self._component_type)
        self._mavsdk = Mavsdk(cfg)
        try:
            await asyncio.wait_for(self._mavsdk.add_any_connection(self.url.mavsdk), timeout_s)
            system = await asyncio.wait_for(
                self._mavsdk.first_autopilot(timeout_s=timeout_s), timeout_s + 1.0
            )
        except MavsdkConnectionError as e:
            await self.close()
            raise AutopilotError(f"cannot open {self.url}: {e}") from e
        except TimeoutError:
            system = None
        if system is None:
            await self.close()
            raise ConnectionTimeout(str(self.url), timeout_s)
        self._system = system
        self._sysid = await system.get_system_id()
        self._last_heartbeat = time.monotonic()  # first_autopilot returned on a HEARTBEAT
        tel = self._telemetry = TelemetryAsync(system)
        self._action = ActionAsync(system)
        self._offboard = OffboardAsync(system)
        direct = self._direct = MavlinkDirectAsync(system)
        self._ardupilot = await system.autopilot_type() == AutopilotType.ARDUPILOT
        self._tasks = [
            self._consume(tel.subscribe_position_velocity_ned(), self._on_position),
            self._consume(tel.subscribe_attitude_quaternion(), self._on_quaternion),
            self._consume(tel.subscribe_armed(), self._on_armed),
            self._consume(tel.subscribe_flight_mode(), self._on_flight_mode),
            self._consume(tel.subscribe_landed_state(), self._on_landed_state),
            self._consume(tel.subscribe_in_air(), self._on_in_air),
            self._consume(tel.subscribe_health_all_ok(), self._on_health),
            self._consume(direct.subscribe_message("HEARTBEAT"), self._on_heartbeat),
            self._consume(direct.subscribe_message("HOME_POSITION"), self._on_home),
            self._consume(direct.subscribe_message("STATUSTEXT"), self._on_text),
        ]
        log.info(
            "connected to %s: system %d, %s (MAVSDK %s)",
            self.url,
            self._sysid,
            "ArduPilot" if self._ardupilot else "PX4",
            await self._mavsdk.version(),
        )
        if self._ardupilot:  # it streams nothing unasked (issue 16 #7)
            for msg_id, rate_hz in apm.STREAMS_HZ.items():
                await self._direct_command(
                    f"SET_MESSAGE_INTERVAL {msg_id}",
                    apm.interval_command(self._sysid, 1, msg_id, rate_hz),
                    timeout_s,
                )

    def _consume(
        self, stream: AsyncIterator[T], on_item: Callable[[T], None]
    ) -> asyncio.Task[None]:
        async def run() -> None:
            gen: Any = stream
            try:
                async for item in gen:
                    on_item(item)
            except asyncio.CancelledError:
                raise
            except Exception:  # a broken stream must not take the others down
                log.exception("MAVSDK stream %s ended", getattr(on_item, "__name__", on_item))
            finally:
                with contextlib.suppress(Exception):
                    await gen.aclose()  # unsubscribes (the generator's finally)

        return asyncio.create_task(run(), name=f"mavsdk-{getattr(on_item, '__name__', 'stream')}")

    async def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        self._tasks = []
        if self._mavsdk is not None:
            self._mavsdk.destroy()  # plugins are destroyed with their system

    # --- streams ----------------------------------------------------------------------
    def _on_position(self, pv: Any) -> None:
        self._p_local = np.array([pv.position.north_m, pv.position.east_m, pv.position.down_m])
        self._origin.ground(
            self._p_local, not self._armed and self._landed_state == LANDED_ON_GROUND
        )
        self._v_ned = np.array(
            [pv.velocity.north_m_s, pv.velocity.east_m_s, pv.velocity.down_m_s], dtype=float
        )
        self._last_position = time.monotonic()
        # MAVSDK's PositionVelocityNed carries no stamp: the autopilot time known on arrival
        # (the attitude stream's), which lags the true one by at most an attitude period.
        self._position_stamp_s = self._stamp_s

    def _on_quaternion(self, q: Any) -> None:
        self._q = np.array([q.w, q.x, q.y, q.z], dtype=float)
        w, x, y, z = self._q
        self._yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        if q.timestamp_us:
            self._stamp_s = q.timestamp_us / 1e6  # ATTITUDE_QUATERNION.time_boot_ms

    def _on_armed(self, armed: bool) -> None:
        self._armed = bool(armed)

    def _on_flight_mode(self, mode: Any) -> None:
        if not self._ardupilot:  # ArduCopter's mode comes from its HEARTBEAT (_on_heartbeat)
            self._mode = mode_name(mode)

    def _on_landed_state(self, state: Any) -> None:
        self._landed_state = int(state)

    def _on_in_air(self, in_air: bool) -> None:
        self._in_air = bool(in_air)

    def _on_health(self, ok: bool) -> None:
        self._health_ok = bool(ok)

    def _on_text(self, msg: Any) -> None:
        if msg.system_id == self._sysid:
            with contextlib.suppress(ValueError, KeyError, TypeError):
                f = json.loads(msg.fields_json)
                for text in self._texts.add_message(
                    str(f["text"]), int(f.get("id", 0)), int(f.get("chunk_seq", 0))
                ):
                    self._last_text = text

    def _on_heartbeat(self, msg: Any) -> None:
        if msg.system_id == self._sysid and msg.component_id == 1:
            self._last_heartbeat = time.monotonic()
            if self._ardupilot:
                self._mode = apm.heartbeat_mode(msg.fields_json) or self._mode

    def _on_home(self, msg: Any) -> None:
        if msg.system_id != self._sysid:
            return
        try:
            f = json.loads(msg.fields_json)
            self._home_local = np.array([f["x"], f["y"], f["z"]], dtype=float)
            self._origin.home(self._home_local)
        except (ValueError, KeyError, TypeError):
            log.warning("HOME_POSITION without local x/y/z: %.200s", msg.fields_json)

    def telemetry(self) -> Telemetry:
        p = self._origin.relative(self._p_local)
        return Telemetry(
            stamp_s=self._stamp_s,
            p_ned_m=p.copy(),
            v_ned_m_s=self._v_ned.copy(),
            q_ned_frd=self._q.copy(),
            yaw_rad=self._yaw,
            armed=self._armed,
            mode=self._mode,
            offboard=self._mode == self._offboard_mode,
            in_air=self._in_air or self._landed_state in IN_AIR_STATES,
            landed_state=self._landed_state,
            heartbeat_age_s=time.monotonic() - self._last_heartbeat,
            position_age_s=time.monotonic() - self._last_position,
            position_stamp_s=self._position_stamp_s,
        )

    # --- commands ---------------------------------------------------------------------
    def _plugins(self, what: str) -> tuple[ActionAsync, OffboardAsync]:
        if self._closed or self._action is None or self._offboard is None:
            raise NotConnected(f"{self.name}.{what}")
        return self._action, self._offboard

    async def _call(self, what: str, call: Awaitable[T], timeout_s: float = COMMAND_TIMEOUT_S) -> T:
        """One MAVSDK request with our timeout; MAVSDK's result becomes a typed error."""
        try:
            return await asyncio.wait_for(call, timeout_s)
        except TimeoutError:
            raise CommandTimeout(what, 1, timeout_s) from None
        except (ActionError, OffboardError) as e:
            result = getattr(e.result, "name", str(e.result))
            if result == "TIMEOUT":
                raise CommandTimeout(what, 3, 0.5) from e
            raise CommandDenied(what, result) from e

    async def _confirm_mode(self, mode: str, timeout_s: float, mark: int | None = None) -> None:
        """The mode in the telemetry: an accepted command is not the mode (PX4 accepts
        OFFBOARD without setpoints and stays put). ``mark``: the text count before asking."""
        try:
            await wait_for_state(
                self.telemetry, lambda t: t.mode == mode, what=f"mode {mode}", timeout_s=timeout_s
            )
        except StateTimeout as e:
            if mark is None:
                raise
            raise said_since(e, self._texts, mark) from None

    @property
    def _offboard_mode(self) -> str:
        return apm.OFFBOARD_MODE if self._ardupilot else "OFFBOARD"

    # --- the protocol -----------------------------------------------------------------
    async def wait_ready(self, timeout_s: float = 20.0) -> None:
        self._plugins("wait_ready")
        try:
            await wait_for_state(
                self.telemetry,
                ready_check(self._not_ready_reasons, timeout_s, log),
                what="ready",
                timeout_s=timeout_s,
            )
        except StateTimeout as e:
            raise NotReady(self._not_ready_reasons(), timeout_s, e.last) from None

    def _not_ready_reasons(self) -> list[str]:
        reasons = []
        if not self._health_ok:
            reasons.append("MAVSDK health_all_ok is false")
        if time.monotonic() - self._last_position > 1.0:
            reasons.append("no position in the last second")
        if self._home_local is None:
            reasons.append("no HOME_POSITION yet")
        if self._landed_state == LANDED_UNKNOWN:
            # Take-off and landing read it; on a loaded machine MAVSDK's first
            # EXTENDED_SYS_STATE came after position and home (the contract test saw it).
            reasons.append("no landed state (EXTENDED_SYS_STATE) yet")
        return reasons

    async def arm(self, timeout_s: float = 5.0) -> None:
        """Leave a mode that refuses arming first (PX4: LAND, RTL, OFFBOARD), as
        a ground station does (issue 16 #6), then arm."""
        action, _ = self._plugins("arm")
        end = time.monotonic() + timeout_s
        if self._armed:
            return
        if self._ardupilot:  # not MAVSDK's own choice before arming in LAND: BRAKE
            await self._set_mode_ardupilot(apm.ARM_MODE, max(0.05, end - time.monotonic()))
        elif self._mode in NOT_ARMABLE_MODES:
            await self.hold(timeout_s=max(0.05, end - time.monotonic()))
        # PX4 refuses while its pre-arm checks fail after a cold boot (~4.3 s), ArduCopter
        # for longer (FAILED, "Arm: ..." texts).
        await arm_until_accepted(
            lambda: self._call("arm", action.arm(), max(0.05, end - time.monotonic())),
            not_yet=apm.ARM_NOT_YET if self._ardupilot else ARM_NOT_YET,
            left_s=lambda: end - time.monotonic(),
            reason=lambda: self._last_text,
            sleep=asyncio.sleep,
            timeout_s=timeout_s,
            logger=log,
        )
        await wait_for_state(
            self.telemetry,
            lambda t: t.armed,
            what="armed",
            timeout_s=max(0.05, end - time.monotonic()),
        )

    async def disarm(self, timeout_s: float = 5.0) -> None:
        action, _ = self._plugins("disarm")
        end = time.monotonic() + timeout_s
        await self._call("disarm", action.disarm(), timeout_s)
        await wait_for_state(
            self.telemetry,
            lambda t: not t.armed,
            what="disarmed",
            timeout_s=max(0.05, end - time.monotonic()),
        )

    async def takeoff(self, alt_m: float | None = None, timeout_s: float = 30.0) -> None:
        """1. set (or read) the takeoff altitude (PX4 MIS_TAKEOFF_ALT), 2. takeoff,
        3. wait until the climb is over near it, ``at_takeoff_height`` (fails if it disarms)."""
        action, _ = self._plugins("takeoff")
        end = time.monotonic() + timeout_s
        if alt_m is not None and not (math.isfinite(alt_m) and alt_m > 0):
            raise ValueError(f"takeoff: alt_m must be finite and > 0, got {alt_m}")
        if alt_m is not None:
            await self._call("set_takeoff_altitude", action.set_takeoff_altitude(float(alt_m)))
            target_m = float(alt_m)
        else:
            target_m = float(
                await self._call("get_takeoff_altitude", action.get_takeoff_altitude())
            )
        await self._call("takeoff", action.takeoff())
        await wait_for_state(
            self.telemetry,
            lambda t: at_takeoff_height(t, target_m),
            what=f"takeoff to {target_m:.2f} m",
            timeout_s=max(0.05, end - time.monotonic()),
            fail=lambda t: None if t.armed else "disarmed",
        )

    async def land(self, timeout_s: float = 60.0, wait: bool = True) -> None:
        action, _ = self._plugins("land")
        end = time.monotonic() + timeout_s
        await self._call("land", action.land())
        if wait:
            await wait_for_state(
                self.telemetry,
                lambda t: not t.armed and t.landed_state in (LANDED_ON_GROUND, LANDED_UNKNOWN),
                what="landed and disarmed",
                timeout_s=max(0.05, end - time.monotonic()),
            )

    async def hold(self, timeout_s: float = 5.0) -> None:
        action, _ = self._plugins("hold")
        end = time.monotonic() + timeout_s
        if self._ardupilot:  # LOITER: MAVSDK's Hold is BRAKE, which does not arm
            await self._set_mode_ardupilot(apm.HOLD_MODE, timeout_s)
            return
        await self._call("hold", action.hold(), timeout_s)
        await self._confirm_mode("HOLD", min(MODE_CONFIRM_S, max(0.05, end - time.monotonic())))

    async def rtl(self, timeout_s: float = 5.0) -> None:
        action, _ = self._plugins("rtl")
        end = time.monotonic() + timeout_s
        await self._call("return_to_launch", action.return_to_launch(), timeout_s)
        await self._confirm_mode("RTL", min(MODE_CONFIRM_S, max(0.05, end - time.monotonic())))

    async def start_offboard(self, initial: BodyVelocityCommand, timeout_s: float = 5.0) -> None:
        """1. set the first setpoint (MAVSDK starts streaming it at 20 Hz), 2. let 0.3 s of
        it reach PX4 (proof of life), 3. ``offboard.start()``, 4. confirm OFFBOARD."""
        _, offboard = self._plugins("start_offboard")
        check_command(initial)
        end = time.monotonic() + timeout_s
        await self._call(
            "set_velocity_body", offboard.set_velocity_body(to_velocity_body_yawspeed(initial))
        )
        await asyncio.sleep(PROOF_OF_LIFE_S)
        # PX4: OFFBOARD; ArduCopter: MAVSDK asks for GUIDED (4), where setpoints are obeyed.
        mark = self._texts.count
        await self._call("offboard start", offboard.start(), max(0.05, end - time.monotonic()))
        await self._confirm_mode(
            self._offboard_mode, min(MODE_CONFIRM_S, max(0.05, end - time.monotonic())), mark
        )

    async def send_velocity_body(self, cmd: BodyVelocityCommand) -> None:
        _, offboard = self._plugins("send_velocity_body")
        check_command(cmd)
        await self._call(
            "set_velocity_body", offboard.set_velocity_body(to_velocity_body_yawspeed(cmd))
        )

    async def stop_offboard(self, timeout_s: float = 5.0) -> None:
        """``offboard.stop()`` ends MAVSDK's setpoint stream and puts PX4 in Hold (confirmed);
        ArduCopter in BRAKE, which stops the vehicle: then LOITER, as ``hold``."""
        _, offboard = self._plugins("stop_offboard")
        end = time.monotonic() + timeout_s
        await self._call("offboard stop", offboard.stop(), timeout_s)
        if self._ardupilot:
            await self.hold(max(0.05, end - time.monotonic()))
            return
        await self._confirm_mode("HOLD", min(MODE_CONFIRM_S, max(0.05, end - time.monotonic())))
