"""Driver robot (paper eq. 4-5): feed-forward plus PI with anti-windup feedback of the command.

One signed command D_c in [-1, 1]: positive is the acceleration pedal, negative the brake command.
The feed-forward is the force the desired speed trace needs (inertia plus road load) divided by the
force available, which is what eq. 4's K_FF term approximates; the integral carries eq. 4's
K_FB * D_c term as back-calculation anti-windup (K_FB times the saturation excess).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class DriverParams:
    """Gains of the driver robot; errors in km/h, time in s."""

    k_ff: float = 1.0  # feed-forward gain (1 = the model's force exactly)
    k_p: float = 0.12  # per km/h
    k_i: float = 0.06  # per km/h s
    k_fb: float = 2.0  # anti-windup back-calculation, 1/s
    standstill_brake: float = 0.1  # brake held at standstill when the trace asks for 0 km/h


@dataclass(slots=True)
class DriverState:
    """Integrator state of the PI."""

    integral: float = 0.0


@dataclass(slots=True)
class DriverCommand:
    """The robot's pedal positions for one step."""

    accel_pedal: float  # 0..1
    brake_cmd: float  # 0..1


def driver_step(
    p: DriverParams,
    state: DriverState,
    speed_desired_next_kmh: float,
    speed_desired_kmh: float,
    speed_kmh: float,
    feedforward_force_n: float,
    max_tractive_force_n: float,
    max_brake_force_n: float,
    dt_s: float,
) -> tuple[DriverCommand, DriverState]:
    """Pedal and brake for the coming step: feed-forward takes the trace from its present to
    its next desired speed, the PI corrects the present tracking error."""
    if speed_desired_next_kmh <= 0.0 and speed_desired_kmh <= 0.0 and speed_kmh < 0.5:
        # Stand still with the brake held, integrator reset (a robot at a red light).
        return DriverCommand(0.0, p.standstill_brake), DriverState(0.0)
    error = speed_desired_kmh - speed_kmh
    if feedforward_force_n >= 0.0:
        ff = feedforward_force_n / max(max_tractive_force_n, 1.0)
    else:
        ff = feedforward_force_n / max(max_brake_force_n, 1.0)
    raw = p.k_ff * ff + p.k_p * error + state.integral
    cmd = min(1.0, max(-1.0, raw))
    integral = state.integral + (p.k_i * error + p.k_fb * (cmd - raw)) * dt_s
    if cmd >= 0.0:
        return DriverCommand(cmd, 0.0), DriverState(integral)
    return DriverCommand(0.0, -cmd), DriverState(integral)
