"""Offline simulation: plant and VCU in one process, one call per step. The reference run."""

from __future__ import annotations

import operator
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
import pandas as pd

from hil.sim.config import RunConfig
from plant.cycle import Cycle
from plant.model import NodeReport, Plant, PlantState, Sensed, StepRecord
from plant.vehicle import KMH_PER_MPS
from vcu_sim.interface import Mode, VcuInputs, VcuOutputs
from vcu_sim.strategies import SplitStrategy, make_strategy
from vcu_sim.vcu import Vcu

TRACE_COLUMNS = (
    "time_s", "speed_desired_kmh", "speed_kmh", "distance_m", "accel_pedal", "brake_cmd", "mode",
    "drive_torque_demand_nm", "brake_torque_demand_nm", "alpha", "em1_torque_nm",
    "em2_torque_nm", "em1_speed_rpm", "em2_speed_rpm", "em1_efficiency", "em2_efficiency",
    "em1_power_kw", "em2_power_kw", "em1_loss_kw", "em2_loss_kw", "friction_brake_power_kw",
    "hyd_brake_front_nm", "hyd_brake_rear_nm", "battery_power_kw", "battery_current_a",
    "battery_voltage_v", "soc", "vcu_compute_us",
)  # fmt: skip
_W_FIELDS = {f.name for f in fields(StepRecord) if f.name.endswith("_w")}
#: What the VCU acquires from the plant's nodes: the VcuInputs fields before the harness's own
#: ``inputs_valid`` (the DBC signal names), read from the plant's report by name.
_VCU_INPUT_NAMES = [f.name for f in fields(VcuInputs)]
_REPORTED = tuple(_VCU_INPUT_NAMES[: _VCU_INPUT_NAMES.index("inputs_valid")])
_read_report = operator.attrgetter(*_REPORTED)


def vcu_inputs(report: NodeReport) -> VcuInputs:
    """The VCU's inputs from the plant's report, each field read by its name (valid: there is
    no bus in between). Positional, in VcuInputs' order: a keyword dict costs 2 us a step."""
    return VcuInputs(*_read_report(report))


@dataclass
class SimResult:
    """A run's per-step trace (DataFrame, ``TRACE_COLUMNS`` plus energy terms) and summary."""

    trace: pd.DataFrame
    summary: dict[str, Any]


def build_vcu(cfg: RunConfig, strategy: SplitStrategy | None = None) -> Vcu:
    """The VCU of a configuration with its strategy (or the one given)."""
    if strategy is None:
        cal = cfg.vcu.calibration
        strategy = make_strategy(cfg.strategy, cal.efficiency_map, cal.envelope)
    return Vcu(cfg.vcu, strategy)


def build_plant(cfg: RunConfig, cycle: Cycle | None = None) -> Plant:
    """The plant of a configuration playing the (configured) cycle at the configured step."""
    cycle = cycle or cfg.cycle()
    return Plant(cfg.plant, cycle.at_step(cfg.dt_s))


def records_to_trace(
    records: Iterable[StepRecord], outputs: Iterable[VcuOutputs], compute_us: Iterable[float]
) -> pd.DataFrame:
    """Assemble the trace from per-step plant records and VCU outputs (powers in kW)."""
    recs = list(records)
    outs = list(outputs)
    cols: dict[str, Any] = {}
    for f in fields(StepRecord):
        vals = np.fromiter((getattr(r, f.name) for r in recs), float, len(recs))
        if f.name in _W_FIELDS:
            cols[f.name[:-2] + "_kw"] = vals / 1000.0
        else:
            cols[f.name] = vals
    for name in ("mode", "alpha", "drive_torque_demand_nm", "brake_torque_demand_nm"):
        cols[name] = np.fromiter((getattr(o, name) for o in outs), float, len(outs))
    cols["mode"] = cols["mode"].astype(np.int16)
    cols["brake_fallback"] = cols["brake_fallback"].astype(bool)
    cols["vcu_compute_us"] = np.asarray(list(compute_us), float)
    df = pd.DataFrame(cols)
    order = [c for c in TRACE_COLUMNS if c in df] + [c for c in df if c not in TRACE_COLUMNS]
    return df[order]


def simulate(
    cfg: RunConfig,
    cycle: Cycle | None = None,
    *,
    strategy: SplitStrategy | None = None,
    progress: bool = False,
    on_step: Callable[[int, StepRecord, VcuOutputs], None] | None = None,
    quantize: bool = False,
) -> SimResult:
    """Run a whole cycle offline and return the trace and the summary.

    ``quantize`` passes the VCU's inputs and outputs through their DBC signals (scaling,
    rounding, clamping): the run then sees exactly what a HIL run over CAN sees."""
    q = None
    if quantize:
        from hil.sim.quantize import DbcQuantizer

        q = DbcQuantizer()
    cycle = cycle or cfg.cycle()
    plant = build_plant(cfg, cycle)
    vcu = build_vcu(cfg, strategy)
    state: PlantState = plant.initial_state(cfg.soc0)
    records: list[StepRecord] = []
    outputs: list[VcuOutputs] = []
    compute_ns: list[int] = []
    clock = time.perf_counter_ns
    t_wall = time.perf_counter()
    steps: Iterable[int] = range(plant.n_steps)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=plant.n_steps, delay=1.0, unit="step", leave=False)
    for _k in steps:
        sensed: Sensed = plant.sense(state)
        inp = vcu_inputs(sensed.report)
        if q is not None:
            inp = q.inputs(inp)
        t0 = clock()
        out = vcu.step(inp)
        compute_ns.append(clock() - t0)
        if q is not None:
            out = q.outputs(out)
        state, rec = plant.step(state, sensed, out)
        records.append(rec)
        outputs.append(out)
        if on_step is not None:
            on_step(_k, rec, out)
        if bar is not None and _k % 500 == 0:
            bar.update(500 if _k else 1)
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - t_wall
    trace = records_to_trace(records, outputs, (c / 1000.0 for c in compute_ns))
    summary = summarize(trace, cfg, cycle, vcu.strategy.name, wall)
    return SimResult(trace, summary)


def energy_terms_kwh(trace: pd.DataFrame, dt_s: float) -> dict[str, float]:
    """Integrated energies of a trace (kWh): battery, and where it went."""
    h = dt_s / 3600.0
    s = {
        "battery": trace["battery_power_kw"].sum() * h,
        "motor_loss": (trace["em1_loss_kw"] + trace["em2_loss_kw"]).sum() * h,
        "drivetrain_loss": trace["drivetrain_loss_kw"].sum() * h,
        "road_load": trace["road_load_power_kw"].sum() * h,
        "friction_brake": trace["friction_brake_power_kw"].sum() * h,
        "battery_joule": trace["battery_joule_kw"].sum() * h,
        "kinetic": trace["kinetic_power_kw"].sum() * h,
    }
    s["regen_electric"] = (
        -(trace["em1_power_kw"].clip(upper=0) + trace["em2_power_kw"].clip(upper=0)).sum() * h
    )
    return {k: float(v) for k, v in s.items()}


def _and_after(mask: np.ndarray, dt_s: float, recover_s: float) -> np.ndarray:
    """The steps of ``mask`` and the ``recover_s`` after each of them."""
    if not mask.any():
        return mask
    kernel = np.ones(int(round(recover_s / dt_s)) + 1)
    return np.convolve(mask.astype(float), kernel)[: len(mask)] > 0


def torque_limited(trace: pd.DataFrame, dt_s: float, recover_s: float = 3.0) -> np.ndarray:
    """Steps where the driver saturates (full pedal or brake) or recovers from it."""
    sat = (trace["accel_pedal"].to_numpy() >= 0.999) | (trace["brake_cmd"].to_numpy() >= 0.999)
    return _and_after(sat, dt_s, recover_s)


def speed_limited(trace: pd.DataFrame, cfg: RunConfig, behind_kmh: float = 0.1) -> np.ndarray:
    """Steps where the cycle asks for more speed than the motors allow: the desired speed is
    where the motors' torque tapers to zero at their maximum speed (or above it) and the
    vehicle is more than ``behind_kmh`` behind it."""
    env = cfg.plant.motor.envelope
    rpm_per_kmh = cfg.plant.vehicle.motor_speed_rpm(1.0 / KMH_PER_MPS)
    desired = trace["speed_desired_kmh"].to_numpy()
    behind = desired - trace["speed_kmh"].to_numpy() > behind_kmh
    return behind & (desired * rpm_per_kmh >= env.taper_from_rpm)


def count_switches(trace: pd.DataFrame) -> int:
    """Number of changes between single-motor and dual-motor drive over the driving steps."""
    drive = trace["mode"].to_numpy() == int(Mode.ELECTRIC)
    t1 = trace["em1_torque_nm"].to_numpy()[drive]
    t2 = trace["em2_torque_nm"].to_numpy()[drive]
    dual = (t1 > 1e-9) & (t2 > 1e-9)
    return int(np.count_nonzero(np.diff(dual.astype(np.int8))))


def summarize(
    trace: pd.DataFrame, cfg: RunConfig, cycle: Cycle, strategy: str, wall_s: float
) -> dict[str, Any]:
    """The run summary of DESIGN.md 'Results' (saving vs single is added by the caller)."""
    dt = cfg.dt_s
    e = energy_terms_kwh(trace, dt)
    dist_km = float(trace["distance_m"].iloc[-1]) / 1000.0
    err = trace["speed_kmh"].to_numpy() - trace["speed_desired_kmh"].to_numpy()
    lim = torque_limited(trace, dt)
    fast = speed_limited(trace, cfg)
    limited = lim | _and_after(fast, dt, 3.0)
    free = err[~limited] if (~limited).any() else err
    sinks = (
        e["motor_loss"]
        + e["drivetrain_loss"]
        + e["road_load"]
        + e["friction_brake"]
        + e["battery_joule"]
        + e["kinetic"]
    )
    comp = trace["vcu_compute_us"].to_numpy()
    sim_s = len(trace) * dt
    return {
        "cycle": cycle.name,
        "strategy": strategy if cfg.plant.powertrain == "dual" else "single",
        "powertrain": cfg.plant.powertrain,
        "regen": bool(cfg.vcu.regen_enabled),
        "seed": int(cfg.strategy.seed),
        "step_s": dt,
        "duration_s": sim_s,
        "distance_km": dist_km,
        "motor_loss_kwh": e["motor_loss"],
        "battery_energy_kwh": e["battery"],
        "consumption_kwh_per_100km": e["battery"] / dist_km * 100.0
        if dist_km > 0
        else float("nan"),
        "regen_energy_kwh": e["regen_electric"],
        "friction_brake_kwh": e["friction_brake"],
        "energy_balance_residual_pct": (e["battery"] - sinks) / e["battery"] * 100.0
        if e["battery"]
        else 0.0,
        "soc_start": float(cfg.soc0),
        "soc_end": float(trace["soc"].iloc[-1]),
        "tracking_error_max_kmh": float(np.max(np.abs(err))),
        "tracking_error_rms_kmh": float(np.sqrt(np.mean(err**2))),
        "tracking_error_max_unlimited_kmh": float(np.max(np.abs(free))),
        "torque_limited_s": float(lim.sum() * dt),
        "speed_limited_s": float(fast.sum() * dt),
        "single_dual_switches": count_switches(trace),
        "vcu_compute_median_us": float(np.nanmedian(comp) if np.isfinite(comp).any() else np.nan),
        "vcu_compute_p99_us": float(
            np.nanpercentile(comp, 99) if np.isfinite(comp).any() else np.nan
        ),
        "compute_s_per_sim_s": float(np.nansum(comp) / 1e6 / sim_s),
        "wall_s": float(wall_s),
    }


def add_single_reference(cfg: RunConfig, summary: dict[str, Any]) -> None:
    """Add the single-motor powertrain's consumption (offline) and the saving against it."""
    if cfg.plant.powertrain != "dual" or "consumption_kwh_per_100km" not in summary:
        return
    c_ref = simulate(single_config(cfg)).summary["consumption_kwh_per_100km"]
    summary["single_consumption_kwh_per_100km"] = c_ref
    summary["saving_vs_single_pct"] = (c_ref - summary["consumption_kwh_per_100km"]) / c_ref * 100.0


def single_config(cfg: RunConfig) -> RunConfig:
    """The same configuration with the single-motor powertrain."""
    return cfg.with_overrides({"powertrain.type": "single"})


def with_strategy(cfg: RunConfig, name: str, **kw: Any) -> RunConfig:
    """The same configuration with another strategy (and strategy settings)."""
    return replace(cfg, strategy=replace(cfg.strategy, name=name, **kw))
