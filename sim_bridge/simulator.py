"""VesselSimulator: servo + environment + MMG + RK4 at a fixed step (the sim_bridge facade).

Time is simulated time only: it advances by `dt_s` per `step()`; no wall clock.
Per step: the servo advances exactly (rate, then angle limit) and the plant sees the
rudder as a linear ramp from the old to the new actual angle within the step; the
environmental loads and the current are evaluated once at the start of the step and
held over the RK4 stages (they vary on time scales of tens of seconds).
"""
from __future__ import annotations

import math
from typing import Protocol

from sim_bridge.mmg import CALM, ExternalLoads, MmgModel, ShipState
from sim_bridge.servo import RudderServo
from sim_bridge.vessel import VesselParams


class LoadSource(Protocol):
    """What the simulator needs from an environment (sim_bridge.environment.Environment)."""

    def loads(self, t_s: float, state: ShipState, params: VesselParams) -> ExternalLoads: ...

    def advance(self, t_s: float, dt: float) -> None: ...


class VesselSimulator:
    """One simulated ship.

    Args:
        params: vessel. env: environment (None = calm water, no current).
        initial_state: state at t = 0 (velocities relative to water).
        dt_s: fixed integration step [s], > 0.
        rudder_rad: initial rudder angle [rad].
        propeller_rps: override n_P [rev/s] (None = vessel's self-propulsion value).
    """

    def __init__(self, params: VesselParams, env: LoadSource | None, initial_state: ShipState,
                 dt_s: float, rudder_rad: float = 0.0, propeller_rps: float | None = None) -> None:
        if not dt_s > 0.0:
            raise ValueError(f"dt_s={dt_s}: expected > 0")
        self.params = params
        self.env = env
        self.dt_s = dt_s
        self.model = MmgModel(params, propeller_rps)
        self.servo = RudderServo(params.servo, rudder_rad)
        self._rk4 = self.model.rk4
        self._x = initial_state.as_tuple()
        self._state = initial_state
        self._t_s = 0.0
        self._steps = 0
        self._yaw_accel = 0.0
        self._loads = CALM
        self._x0 = self._x                  # the state at the start of the present step

    @property
    def t_s(self) -> float:
        """Simulated time [s] (steps * dt_s)."""
        return self._t_s

    @property
    def state(self) -> ShipState:
        if self._state is None:
            self._state = ShipState(*self._x)
        return self._state

    @property
    def state_values(self) -> tuple[float, float, float, float, float, float]:
        """The state as (u, v, r, north, east, psi), the ShipState fields' order, without
        building a ShipState (the lockstep loop and the sensors read it every sample)."""
        return self._x

    @property
    def rudder_angle_rad(self) -> float:
        """Servo's actual angle [rad] (what the plant sees)."""
        return self.servo.angle_rad

    @property
    def rudder_command_rad(self) -> float:
        return self.servo.command_rad

    @property
    def yaw_accel_rad_s2(self) -> float:
        """True r_dot over the last step: (r(t) - r(t - dt)) / dt [rad/s^2].

        This is the RK4-weighted mean of r_dot over the step (exactly), used for the
        paper's true disturbance f = r_dot + r/T - (K/T) delta.
        """
        return self._yaw_accel

    def ground_velocity_ne(self) -> tuple[float, float]:
        """Velocity over ground (north, east) [m/s]: water-relative velocity plus current."""
        return self._ground_velocity()

    def _ground_velocity(self) -> tuple[float, float]:
        u, v, _, _, _, psi = self._x
        c, s = math.cos(psi), math.sin(psi)
        ld = self._loads
        return (u * c - v * s + ld.current_north_mps, u * s + v * c + ld.current_east_mps)

    @property
    def sog_mps(self) -> float:
        """Speed over ground [m/s] (water-relative velocity plus current)."""
        vn, ve = self._ground_velocity()
        return math.hypot(vn, ve)

    @property
    def cog_rad(self) -> float:
        """Course over ground [rad], clockwise from north, in (-pi, pi]."""
        vn, ve = self._ground_velocity()
        return math.atan2(ve, vn)

    def step(self, rudder_command_rad: float) -> ShipState:
        """Advance by dt_s with the given rudder command.

        Args:
            rudder_command_rad: demanded rudder [rad], positive to starboard; the servo
                limits it (non-finite demands are ignored by the servo).
        Returns:
            The new state.
        """
        self.advance(rudder_command_rad)
        return self.state

    def advance(self, rudder_command_rad: float) -> None:
        """`step` without building the new ShipState (read `state` or `state_values` after)."""
        self.begin_step()
        self.advance_part(rudder_command_rad, self.dt_s)
        self.end_step()

    def begin_step(self) -> None:
        """Start a step of dt_s: the environment moves on (its draws) and the step's loads and
        current are taken at the present state; they are held over the whole step, however
        it is cut into parts (`advance_part`), as in one RK4 step."""
        self._x0 = self._x
        if self.env is not None:
            x = self._x
            self.env.advance(self._t_s, self.dt_s)
            loads_of = getattr(self.env, "loads_of", None)
            # Environment.loads_of: the same loads from the state's numbers (no ShipState)
            self._loads = (loads_of(self._t_s, x[0], x[1], x[5], self.params) if loads_of is not None
                           else self.env.loads(self._t_s, self.state, self.params))
        else:
            self._loads = CALM

    def advance_part(self, rudder_command_rad: float, dt_s: float) -> None:
        """Advance dt_s (> 0) of the step begun by `begin_step` with this rudder command: the
        servo moves toward it for dt_s, the hull follows (one RK4 step of dt_s). A step may be
        several parts (a command that arrives inside a step acts from then, sim_bridge.sitl's
        free-running loop); their durations add up to dt_s. A part of 0 s changes nothing."""
        if not dt_s > 0.0:
            return
        self.servo.command(rudder_command_rad)
        d0, rate = self.servo.ramp(dt_s)
        x, ld = self._x, self._loads
        self._x = self._rk4(x[0], x[1], x[2], x[3], x[4], x[5], d0, rate,
                            ld.x_n, ld.y_n, ld.n_nm, ld.current_north_mps, ld.current_east_mps, dt_s)
        self._state = None

    def end_step(self) -> None:
        """End the step begun by `begin_step`: time moves by dt_s, and r_dot is the step's."""
        self._yaw_accel = (self._x[2] - self._x0[2]) / self.dt_s
        self._steps += 1
        self._t_s = self._steps * self.dt_s
