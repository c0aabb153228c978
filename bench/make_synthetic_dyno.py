"""Make ``hil/data/samples/dyno_nedc_synthetic.csv``: SYNTHETIC dynamometer data, NOT measured.

We have no measurement of the paper's vehicle. To exercise ``hil validate`` end to end, this script
runs our own offline simulation of the paper's validation case (NEDC capped at 85 km/h, strategy
``even``, no regeneration, SOC 90 % at the start) and perturbs it the way a CAN acquisition of the
real vehicle would differ from the model:

- sampled at 1 Hz (every whole second), like a slow acquisition export;
- speed: delayed by 0.3 s (a transport/filter lag) plus Gaussian noise, sigma 0.3 km/h
  (seeded), never below 0;
- SOC: rounded to steps of 0.4 %, the sampling accuracy of the paper's BMS (the "ladder");
- pack current: Gaussian noise sigma 0.5 A, rounded to 0.05 A (the DBC resolution);
- pack voltage: Gaussian noise sigma 0.05 V, rounded to 0.01 V.

The file's header comment says all of this. Validating against it therefore measures the
perturbation, not the model: a real dyno file goes through the same command.

Usage: ``python bench/make_synthetic_dyno.py [--out FILE] [--seed 0]``
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hil.sim.config import load_config  # noqa: E402
from hil.sim.offline import simulate  # noqa: E402

DEFAULT_OUT = ROOT / "hil" / "data" / "samples" / "dyno_nedc_synthetic.csv"


def perturb(
    trace: pd.DataFrame,
    *,
    sample_s: float = 1.0,
    lag_s: float = 0.3,
    speed_sigma_kmh: float = 0.3,
    soc_step: float = 0.004,
    current_sigma_a: float = 0.5,
    voltage_sigma_v: float = 0.05,
    soc0: float = 0.9,
    seed: int = 0,
) -> pd.DataFrame:
    """The acquisition-like table (``Time[s]``, ``Velocity[km/h]``, ``SOC[%]``, ``Current[A]``,
    ``Voltage[V]``) from a simulated trace; the sample before the first step is the start state."""
    rng = np.random.default_rng(seed)
    t_sim = np.concatenate(([0.0], trace["time_s"].to_numpy(float)))
    v_sim = np.concatenate(([0.0], trace["speed_kmh"].to_numpy(float)))
    soc_sim = np.concatenate(([soc0], trace["soc"].to_numpy(float)))
    i_sim = np.concatenate(([0.0], trace["battery_current_a"].to_numpy(float)))
    u_sim = trace["battery_voltage_v"].to_numpy(float)
    u_sim = np.concatenate(([u_sim[0]], u_sim))
    t = np.arange(0.0, t_sim[-1] + 1e-9, sample_s)
    n = len(t)
    speed = np.interp(t - lag_s, t_sim, v_sim) + rng.normal(0.0, speed_sigma_kmh, n)
    speed = np.maximum(speed, 0.0)
    soc = np.round(np.interp(t, t_sim, soc_sim) / soc_step) * soc_step
    current = np.round((np.interp(t, t_sim, i_sim) + rng.normal(0, current_sigma_a, n)) / 0.05)
    voltage = np.interp(t, t_sim, u_sim) + rng.normal(0, voltage_sigma_v, n)
    return pd.DataFrame(
        {
            "Time[s]": t,
            "Velocity[km/h]": np.round(speed, 2),
            "SOC[%]": np.round(100.0 * soc, 1),
            "Current[A]": np.round(current * 0.05, 2),
            "Voltage[V]": np.round(voltage, 2),
        }
    )


HEADER = (
    "# SYNTHETIC dynamometer data - NOT MEASURED. Made by bench/make_synthetic_dyno.py from the "
    "project's own offline simulation (NEDC capped at 85 km/h, strategy even, no regeneration, "
    "SOC0 0.9).",
    "# Perturbation: 1 Hz samples; speed delayed 0.3 s + Gaussian noise sigma 0.3 km/h (seed {seed}); "
    "SOC rounded to 0.4 % steps (the paper's BMS accuracy); current noise sigma 0.5 A in 0.05 A "
    "steps; voltage noise sigma 0.05 V.",
    "# Validating against this file measures the perturbation, not the model.",
)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="CSV to write")
    ap.add_argument("--seed", type=int, default=0, help="noise seed")
    args = ap.parse_args(argv)
    cfg = load_config(
        overrides={
            "cycle.name": "nedc",
            "strategy.name": "even",
            "vcu.regen": False,
            "simulation.soc_initial": 0.9,
        }
    )
    result = simulate(cfg)
    table = perturb(result.trace, soc0=cfg.soc0, seed=args.seed)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with args.out.open("w", encoding="utf-8", newline="") as fh:
        for line in HEADER:
            fh.write(line.format(seed=args.seed) + "\n")
        table.to_csv(fh, index=False, lineterminator="\n")
    print(
        f"wrote {args.out}: {len(table)} rows, SOC {table['SOC[%]'].iloc[0]} % -> "
        f"{table['SOC[%]'].iloc[-1]} % (simulation: {100 * result.trace['soc'].iloc[-1]:.2f} %)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
