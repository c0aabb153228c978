"""What ``hil test`` writes besides each case's recording: JUnit XML (one test case per
scenario, for Jenkins and GitLab), a Markdown report, and a plot per failed criterion."""

from __future__ import annotations

import datetime
import os
import socket
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hil.testing.criteria import slug

if TYPE_CHECKING:
    from hil.testing.runner import CaseResult
    from hil.testing.scenario import Scenario

__all__ = ["plot_failures", "write_junit", "write_markdown"]

#: trace series that show what a summary field is made of (for a criterion on summary fields)
FIELD_SERIES: dict[str, tuple[str, str]] = {
    "consumption_kwh_per_100km": ("battery_energy_kwh", "battery energy (cumulative), kWh"),
    "battery_energy_kwh": ("battery_energy_kwh", "battery energy (cumulative), kWh"),
    "motor_loss_kwh": ("motor_loss_kwh", "motor loss (cumulative), kWh"),
    "regen_energy_kwh": ("regen_energy_kwh", "regenerated (cumulative), kWh"),
    "friction_brake_kwh": ("friction_brake_kwh", "friction braking (cumulative), kWh"),
    "soc_end": ("soc", "SOC"),
    "soc_start": ("soc", "SOC"),
    "tracking_error_max_kmh": ("speed_error_kmh", "speed error, km/h"),
    "tracking_error_rms_kmh": ("speed_error_kmh", "speed error, km/h"),
    "tracking_error_max_unlimited_kmh": ("speed_error_kmh", "speed error, km/h"),
    "torque_limited_s": ("accel_pedal", "accelerator pedal"),
    "speed_limited_s": ("em1_speed_rpm", "EM1 speed, rpm"),
    "plant_late_commands": ("step_wall_s", "step wall time, s"),
    "plant_held_steps": ("step_wall_s", "step wall time, s"),
    "hil_wall_s": ("step_wall_s", "step wall time, s"),
    "plant_rx_errors": ("e2e_VCU_TorqueCmd", "E2E state of VCU_TorqueCmd"),
    "plant_rx_crc_errors": ("e2e_VCU_TorqueCmd", "E2E state of VCU_TorqueCmd"),
}
_SAFE_SERIES = ("safe_state", "safe state (mode 15 or brake fallback)")


def _series(cols: Mapping[str, np.ndarray], name: str, dt_s: float) -> np.ndarray:
    """A column, or a cumulative energy made of columns (kWh)."""
    if name in cols:
        return np.asarray(cols[name], dtype=float)
    h = dt_s / 3600.0
    if name == "battery_energy_kwh":
        return np.cumsum(cols["battery_power_kw"]) * h
    if name == "motor_loss_kwh":
        return np.cumsum(cols["em1_loss_kw"] + cols["em2_loss_kw"]) * h
    if name == "regen_energy_kwh":
        return (
            np.cumsum(-(np.minimum(cols["em1_power_kw"], 0) + np.minimum(cols["em2_power_kw"], 0)))
            * h
        )
    if name == "friction_brake_kwh":
        return np.cumsum(cols["friction_brake_power_kw"]) * h
    raise KeyError(name)


def _what_to_plot(result: Any) -> list[tuple[str, str]]:
    """(series, label) for one failed criterion: its trace columns, else what its summary fields
    are made of, else the safe state."""
    out = [(c, c) for c in result.columns]
    for f in result.fields:
        if f in FIELD_SERIES and FIELD_SERIES[f] not in out:
            out.append(FIELD_SERIES[f])
    if not out or any(f.startswith(("plant_", "vcu_", "safe_state")) for f in result.fields):
        out.append(_SAFE_SERIES)
    if not result.columns and not result.fields:  # a predicate
        out = [_SAFE_SERIES]
    return out[:3]


def plot_failures(case: CaseResult, sc: Scenario, cols: Mapping[str, np.ndarray]) -> list[Path]:
    """One PNG per failed criterion in the case folder: the speed trace on top, then the series
    the criterion is about, fault windows shaded, safe-state steps marked. Sets ``case.plots``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    t = np.asarray(cols["time_s"], dtype=float)
    dt_s = float(t[1] - t[0]) if len(t) > 1 else 0.1
    fault = np.asarray(cols["in_fault"], dtype=bool)
    safe = np.asarray(cols["safe_state"], dtype=bool)
    paths = []
    for i, r in enumerate(case.results):
        if r.passed:
            continue
        series = _what_to_plot(r)
        fig = Figure(figsize=(10, 2.2 * (1 + len(series))), layout="constrained")
        FigureCanvasAgg(fig)
        axes = fig.subplots(1 + len(series), 1, sharex=True, squeeze=False)[:, 0]
        axes[0].plot(t, cols["speed_desired_kmh"], color="0.5", lw=1, label="desired")
        axes[0].plot(t, cols["speed_kmh"], color="C0", lw=1, label="vehicle")
        axes[0].set_ylabel("speed, km/h")
        axes[0].legend(loc="upper right", fontsize=8)
        for ax, (name, label) in zip(axes[1:], series, strict=True):
            try:
                y = _series(cols, name, dt_s)
            except KeyError:
                continue
            ax.plot(
                t,
                y,
                color="C1",
                lw=1,
                drawstyle="steps-post" if y.dtype == bool or name == "safe_state" else "default",
            )
            ax.set_ylabel(label, fontsize=8)
        for ax in axes:
            _shade(ax, t, fault, color="orange", alpha=0.25)
            _shade(ax, t, safe, color="red", alpha=0.12)
        axes[-1].set_xlabel("run time, s (shaded: fault windows orange, safe state red)")
        fig.suptitle(f"{case.name}: {r.text}\n{r.detail}", fontsize=9)
        path = case.out / f"failed-{i + 1}-{slug(r.text)}.png"
        fig.savefig(path, dpi=80)
        paths.append(path)
    case.plots = paths
    return paths


def _shade(ax: Any, t: np.ndarray, mask: np.ndarray, **kw: Any) -> None:
    if not mask.any():
        return
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    step = float(t[1] - t[0]) if len(t) > 1 else 0.1
    for a, b in zip(starts, ends, strict=True):
        ax.axvspan(t[a], t[b - 1] + step, lw=0, **kw)


# --------------------------------------------------------------------------------------------
# JUnit XML


def write_junit(cases: Sequence[CaseResult], path: Path, *, suite: str = "hil test") -> None:
    """JUnit XML: one <testcase> per scenario; a failed one has a <failure> whose message is
    its first failed criterion with the value and the recording folder, the text all of them
    (an <error> when the harness could not run the case)."""
    errors = sum(c.error for c in cases)
    failures = sum(not c.passed for c in cases) - errors
    total = sum(c.wall_s for c in cases)
    root = ET.Element("testsuites", name=suite, tests=str(len(cases)), failures=str(failures),
                      errors=str(errors), time=f"{total:.3f}")  # fmt: skip
    ts = ET.SubElement(root, "testsuite", name=suite, tests=str(len(cases)),
                       failures=str(failures), errors=str(errors), skipped="0", time=f"{total:.3f}",
                       timestamp=datetime.datetime.now().isoformat(timespec="seconds"),
                       hostname=socket.gethostname())  # fmt: skip
    for c in cases:
        tc = ET.SubElement(ts, "testcase", classname=f"hil.scenarios.{c.scenario.stem}",
                           name=c.name, time=f"{c.wall_s:.3f}", file=str(c.scenario))  # fmt: skip
        props = ET.SubElement(tc, "properties")
        for k, v in (("vcu", c.vcu), ("bus", c.bus), ("recording", str(c.out))):
            ET.SubElement(props, "property", name=k, value=v)
        if not c.passed:
            crit, detail = c.failures[0] if c.failures else ("run", "failed")
            head = f"criterion `{crit}`: {detail}" if crit != "run" else f"run: {detail}"
            f = ET.SubElement(tc, "error" if c.error else "failure",
                              message=f"{head} (recording: {c.out})",
                              type="run" if crit == "run" else "criterion")  # fmt: skip
            f.text = c.report
        out = [f"recording: {c.out}"]
        out += [f"{'ok  ' if r.passed else 'FAIL'} {r.text}: {r.detail}" for r in c.results]
        ET.SubElement(tc, "system-out").text = "\n".join(out)
    ET.indent(root)
    path.parent.mkdir(parents=True, exist_ok=True)
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)


# --------------------------------------------------------------------------------------------
# Markdown


def _rel(p: Path, base: Path) -> str:
    try:
        return os.path.relpath(p, base)
    except ValueError:
        return str(p)


def write_markdown(cases: Sequence[CaseResult], path: Path, *, title: str = "hil test") -> None:
    """REPORT.md: a table of the cases, then each failed one with its failed criteria (value,
    plot) and the folder of its recording."""
    base = path.parent
    n_fail = sum(not c.passed for c in cases)
    lines = [f"# {title}", "",
             f"{len(cases) - n_fail} of {len(cases)} scenarios passed.", "",
             "| scenario | verdict | VCU | bus | wall s | consumption kWh/100 km | failed |",
             "|---|---|---|---|---|---|---|"]  # fmt: skip
    for c in cases:
        cons = c.summary.get("consumption_kwh_per_100km")
        cons_txt = f"{cons:.4f}" if isinstance(cons, float) and cons == cons else ""
        failed = ", ".join(f"`{k}`" for k, _ in c.failures) or ""
        vcu = c.vcu.replace("|", "\\|")
        lines.append(f"| [{c.name}]({_rel(c.out, base)}) | {'pass' if c.passed else '**FAIL**'} "
                     f"| `{vcu}` | {c.bus} | {c.wall_s:.1f} | {cons_txt} | {failed} |")  # fmt: skip
    for c in cases:
        if c.passed:
            continue
        lines += ["", f"## {c.name}: failed", "", f"Scenario `{c.scenario}`, recording "
                  f"[{_rel(c.out, base)}]({_rel(c.out, base)}).", ""]  # fmt: skip
        if c.reason:
            lines += [f"- run: {c.reason}"]
        plots = iter(getattr(c, "plots", []))
        for r in c.results:
            if r.passed:
                continue
            lines.append(f"- `{r.text}`: {r.detail}")
            p = next(plots, None)
            if p is not None:
                lines += ["", f"  ![{r.text}]({_rel(p, base)})", ""]
    lines.append("")
    path.write_text("\n".join(lines))


def summary_line(cases: Sequence[CaseResult]) -> str:
    """One line: how many passed, and the failed names."""
    failed = [c.name for c in cases if not c.passed]
    text = f"{len(cases) - len(failed)} of {len(cases)} scenarios passed"
    return text + (f"; failed: {', '.join(failed)}" if failed else "")


def case_lines(c: CaseResult) -> str:
    """The console lines of one finished case."""
    return c.report


def as_dict(cases: Sequence[CaseResult]) -> dict[str, Any]:
    """results.json: every case's verdict."""
    return {"passed": all(c.passed for c in cases), "cases": [c.to_dict() for c in cases]}
