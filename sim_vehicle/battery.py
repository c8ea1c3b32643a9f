"""The flight battery: charge drained by the motors' thrust, voltage that sags under load.

Pure and scalar; the autopilot advances it once per physics tick with the truth model's
thrust. A LiPo pack of ``cells`` in series:

* current: ``I = I_avionics + I_hover (T / T_hover)^1.5`` while armed (momentum theory:
  rotor power grows as thrust^3/2 at a fixed voltage), ``I_avionics`` alone disarmed;
* charge: ``Q -= I dt``; the remaining share is ``Q / Q_capacity`` (what BATTERY_STATUS
  and SYS_STATUS report, in %);
* voltage: open-circuit ``cells (V_empty + share (V_charged - V_empty))`` (linear, as
  PX4's voltage-based estimate assumes), minus the sag ``I R_internal``.

The thresholds are PX4's (``BAT_LOW_THR`` 0.15, ``BAT_CRIT_THR`` 0.07,
``BAT_EMERGEN_THR`` 0.05) and :func:`failsafe_action` applies PX4's
``COM_LOW_BAT_ACT = 3``: warn at low, return (RTL) at critical, land at emergency.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from sim_vehicle.errors import ParamError


class ChargeState(enum.IntEnum):
    """MAV_BATTERY_CHARGE_STATE values."""

    OK = 1
    LOW = 2
    CRITICAL = 3
    EMERGENCY = 4


class BatteryAction(enum.Enum):
    """What the low-battery failsafe asks of the autopilot."""

    NONE = "none"
    WARN = "warn"
    RETURN = "return"
    LAND = "land"


@dataclass(frozen=True)
class BatteryParams:
    """A pack and its PX4 thresholds (SI units; currents in A, charge in mAh)."""

    capacity_mah: float = 10_000.0  # a 6S 10 Ah pack, common on hexacopters
    cells: int = 6
    cell_empty_v: float = 3.5  # PX4 BAT_V_EMPTY
    cell_charged_v: float = 4.05  # PX4 BAT_V_CHARGED
    internal_resistance_ohm: float = 0.02  # whole pack
    hover_current_a: float = 30.0  # about 20 min of hover from full
    avionics_current_a: float = 0.5
    low_share: float = 0.15  # BAT_LOW_THR
    critical_share: float = 0.07  # BAT_CRIT_THR
    emergency_share: float = 0.05  # BAT_EMERGEN_THR
    initial_share: float = 1.0

    def __post_init__(self) -> None:
        for name in ("capacity_mah", "cell_empty_v", "hover_current_a"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ParamError(f"BatteryParams.{name} must be finite and > 0, got {value!r}")
        if not 1 <= self.cells <= 14:
            raise ParamError(f"BatteryParams.cells must be in 1..14, got {self.cells!r}")
        if not self.cell_charged_v > self.cell_empty_v:
            raise ParamError("BatteryParams.cell_charged_v must exceed cell_empty_v")
        if not (self.internal_resistance_ohm >= 0.0 and self.avionics_current_a >= 0.0):
            raise ParamError("BatteryParams: resistance and avionics current must be >= 0")
        if not 0.0 < self.emergency_share < self.critical_share < self.low_share < 1.0:
            raise ParamError("BatteryParams: need 0 < emergency < critical < low share < 1")
        if not 0.0 < self.initial_share <= 1.0:
            raise ParamError(f"BatteryParams.initial_share must be in (0, 1]: {self.initial_share}")


class Battery:
    """The pack's state; :meth:`advance` once per physics tick."""

    def __init__(self, params: BatteryParams) -> None:
        self.params = params
        self.consumed_mah = params.capacity_mah * (1.0 - params.initial_share)
        self.current_a = params.avionics_current_a
        self.energy_consumed_j = 0.0

    def advance(self, dt_s: float, thrust01: float, hover_thrust01: float, armed: bool) -> None:
        """Drain the pack for ``dt_s`` at the current drawn by ``thrust01``."""
        p = self.params
        current = p.avionics_current_a
        if armed:
            current += p.hover_current_a * (max(thrust01, 0.0) / hover_thrust01) ** 1.5
        self.current_a = current
        if self.consumed_mah < p.capacity_mah:
            self.energy_consumed_j += self.voltage_v * current * dt_s
        self.consumed_mah = min(p.capacity_mah, self.consumed_mah + current * dt_s / 3.6)

    @property
    def remaining_share(self) -> float:
        """Charge left, 0..1."""
        return max(0.0, 1.0 - self.consumed_mah / self.params.capacity_mah)

    @property
    def open_circuit_v(self) -> float:
        p = self.params
        return p.cells * (
            p.cell_empty_v + self.remaining_share * (p.cell_charged_v - p.cell_empty_v)
        )

    @property
    def voltage_v(self) -> float:
        """Terminal voltage under the present load (sag ``I R``)."""
        p = self.params
        return max(0.0, self.open_circuit_v - self.current_a * p.internal_resistance_ohm)

    @property
    def time_remaining_s(self) -> float:
        """At the present current, until empty."""
        left_mah = self.params.capacity_mah - self.consumed_mah
        return 3.6 * left_mah / self.current_a if self.current_a > 0.0 else math.inf

    @property
    def charge_state(self) -> ChargeState:
        p, share = self.params, self.remaining_share
        if share <= p.emergency_share:
            return ChargeState.EMERGENCY
        if share <= p.critical_share:
            return ChargeState.CRITICAL
        if share <= p.low_share:
            return ChargeState.LOW
        return ChargeState.OK


def failsafe_action(state: ChargeState, previous: ChargeState, flying: bool) -> BatteryAction:
    """PX4's COM_LOW_BAT_ACT 3 on a change of charge state: warn at low, return at
    critical, land at emergency; only in flight, and only when the state gets worse."""
    if state <= previous or not flying:
        return BatteryAction.NONE
    if state is ChargeState.EMERGENCY:
        return BatteryAction.LAND
    if state is ChargeState.CRITICAL:
        return BatteryAction.RETURN
    return BatteryAction.WARN
