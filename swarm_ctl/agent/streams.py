"""The telemetry an agent asks of its vehicle's link, and — on a link with a byte budget — keeping
what it asks for inside that budget as the link's other traffic changes.

At start the agent asks for LOCAL_POSITION_NED and ATTITUDE at ``telemetry_rate_hz`` and
GLOBAL_POSITION_INT at 1 Hz, and stops the streams nothing in it reads (:data:`UNUSED_STREAMS`; on a
budget also :data:`BUDGET_UNUSED_STREAMS`). With ``vehicles[].link_budget_bytes_s`` the rates are
fitted to the budget (:func:`swarm_ctl.link.budget.fit_stream_rates`), first with a guessed reserve
for what the agent cannot stop; then every :data:`BUDGET_PERIOD_S` the reserve is *measured*::

    other = measured bytes/s in − Σ_k measured rate_k · frame_bytes_k      (camera, gimbal, ACKs, status)

and the rates are fitted again with ``reserve = other`` — asked for anew when a rate moved by more
than :data:`REFIT_TOLERANCE` — so a camera or a gimbal sharing the link does not fill the radio's
queue (a full SiK buffer is ≈ 0.7 s of latency, measured on the emulator's radio).
"""

from __future__ import annotations

import asyncio
import logging

from swarm_ctl.errors import CommandError, LinkError, LinkTimeout
from swarm_ctl.link.budget import DEFAULT_RESERVE_BYTES_S, StreamPlan, fit_stream_rates
from swarm_ctl.link.health import CounterRate
from swarm_ctl.wire.sizes import frame_bytes

log = logging.getLogger(__name__)

#: Streams PX4 sends on the offboard link that nothing in the agent reads; stopped at start-up with
#: SET_MESSAGE_INTERVAL(-1) (PX4: interval < 0 = stop, mavlink_receiver.cpp set_message_interval),
#: pymavlink backend only (MAVSDK's own plugins may want them). PX4 SITL's onboard link streams
#: ≈ 280 messages/s; ≈ 120 of them are the IMU, odometry and actuator streams below.
UNUSED_STREAMS = ("ATTITUDE_QUATERNION", "ALTITUDE", "GPS_RAW_INT", "GIMBAL_MANAGER_STATUS",
                  "HIGHRES_IMU", "ODOMETRY", "DISTANCE_SENSOR", "SERVO_OUTPUT_RAW", "ATTITUDE_TARGET",
                  "VFR_HUD")
#: also stopped on a link with a byte budget (nothing in the agent reads them either; PX4's onboard
#: link sends POSITION_TARGET_LOCAL_NED at 10 Hz ≈ 0.6 kB/s)
BUDGET_UNUSED_STREAMS = ("POSITION_TARGET_LOCAL_NED", "OPEN_DRONE_ID_LOCATION", "OPEN_DRONE_ID_SYSTEM",
                         "ESTIMATOR_STATUS", "SCALED_PRESSURE", "VIBRATION", "SYSTEM_TIME")
#: the least position / attitude rate a budget may leave the control loop (Δt = 0.1 s: two samples a tick)
BUDGET_MIN_RATE_HZ = 20.0
#: how often the reserve is measured and the rates fitted again (s, wall clock)
BUDGET_PERIOD_S = 4.0
#: a new fit is asked for when a rate moved by more than this fraction
REFIT_TOLERANCE = 0.1


class LinkStreams:
    """``await request()`` once the link is up; ``await keep_budget()`` runs until cancelled."""

    def __init__(self, link, name: str, rate_hz: float, budget_bytes_s: float | None, signed: bool) -> None:
        self.link, self.name, self.budget_bytes_s, self.signed = link, name, budget_bytes_s, signed
        self.wanted_hz = {"LOCAL_POSITION_NED": rate_hz, "ATTITUDE": rate_hz, "GLOBAL_POSITION_INT": 1.0}
        floor = min(rate_hz, BUDGET_MIN_RATE_HZ)
        self.min_hz = {"LOCAL_POSITION_NED": floor, "ATTITUDE": floor}
        #: the rates fitted to the budget (None: no budget)
        self.plan: StreamPlan | None = None
        #: the measured bytes/s beside the requested streams (None until measured)
        self.other_bytes_s: float | None = None
        self._requested = asyncio.Event()  # the start-up requests are through (PX4 streams as asked)
        self._misfits = 0  # consecutive fits that did not fit

    def _fit(self, reserve_bytes_s: float) -> StreamPlan:
        assert self.budget_bytes_s is not None
        plan = fit_stream_rates(self.budget_bytes_s, self.wanted_hz, self.min_hz, signed=self.signed,
                                reserve_bytes_s=reserve_bytes_s)
        self._misfits = 0 if plan.fits else self._misfits + 1
        if self._misfits == 2:  # twice in a row (one window may still hold a burst): say it once
            log.warning("%s: the link's %g B/s cannot carry LOCAL_POSITION_NED and ATTITUDE at %g Hz beside "
                        "%.0f B/s of other traffic (%.0f B/s of %.0f usable)", self.name, self.budget_bytes_s,
                        self.min_hz["ATTITUDE"], reserve_bytes_s, plan.bytes_s, plan.usable_bytes_s)
        return plan

    async def _ask(self, rates: dict[str, float]) -> None:
        for msg, hz in rates.items():
            try:
                await self.link.set_message_interval(msg, hz)
            except (CommandError, LinkTimeout) as exc:
                log.debug("%s: %s at %g Hz not set: %s", self.name, msg, hz, exc)

    async def request(self) -> None:
        """Best effort: ask for the rates the control loop wants (PX4 may refuse some); stop the rest."""
        rates = dict(self.wanted_hz)
        if self.budget_bytes_s is not None:
            self.plan = self._fit(DEFAULT_RESERVE_BYTES_S)
            rates = dict(self.plan.rates_hz)
        if self.link.backend == "pymavlink":
            stops = UNUSED_STREAMS + (BUDGET_UNUSED_STREAMS if self.budget_bytes_s is not None else ())
            rates.update({m: 0.0 for m in stops})
        try:
            await self._ask(rates)
        finally:
            self._requested.set()

    def _bytes_in(self) -> int | None:
        try:
            return int(self.link.endpoint.stats.bytes_in)
        except (LinkError, AttributeError):  # not started, or a backend without the counter
            return None

    async def keep_budget(self) -> None:
        """Measure the other traffic every BUDGET_PERIOD_S and fit the rates to it (module docstring)."""
        if self.budget_bytes_s is None or self._bytes_in() is None:
            return
        loop = asyncio.get_running_loop()
        # measure from one period after the start-up requests (≈ 3 s on a 57600-baud line): before,
        # the vehicle still sends what the agent stops
        await self._requested.wait()
        await asyncio.sleep(BUDGET_PERIOD_S)
        counter = CounterRate(min_dt_s=0.0)
        counter.start(loop.time(), self._bytes_in() or 0)
        while True:
            await asyncio.sleep(BUDGET_PERIOD_S)
            now, total = loop.time(), self._bytes_in()
            if total is None:
                return
            measured = counter.read(now, total)
            health = self.link.health
            streams = sum(health.rate_hz(k, now) * frame_bytes(k, self.signed) for k in self.wanted_hz)
            self.other_bytes_s = other = max(0.0, measured - streams)
            plan = self._fit(other)
            old = self.plan.rates_hz if self.plan is not None else {}
            moved = {k: r for k, r in plan.rates_hz.items()
                     if abs(r - old.get(k, 0.0)) > REFIT_TOLERANCE * max(old.get(k, 0.0), 1e-9)}
            self.plan = plan
            if moved:
                log.info("%s: %.0f B/s arrive beside the streams; asking for %s", self.name, other,
                         ", ".join(f"{k} {r:.1f} Hz" for k, r in moved.items()))
                await self._ask(moved)

    def summary(self) -> dict | None:
        """The budget part of the link's status (None without a budget)."""
        if self.plan is None:
            return None
        return {"bytes_s": self.budget_bytes_s, "planned_bytes_s": round(self.plan.bytes_s),
                "other_bytes_s": None if self.other_bytes_s is None else round(self.other_bytes_s),
                "fits": self.plan.fits}

