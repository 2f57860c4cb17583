"""The README's numbers of the real-hardware study, read from ``results/hardware/`` (written by
``experiments/hardware_study.py``): per run, the first falling mass ideal and under the envelope,
the torque per wheel each mass needs, the first falling mass at each delay, and the five cases
against the ideal ones.

Run: ``python experiments/hardware_claims.py [results]``.
"""

from __future__ import annotations

import pathlib
import sys

import numpy as np
import pandas as pd


def first_fall(d: pd.DataFrame, by: str) -> pd.Series:
    """For each value of ``by``: the smallest mass at which some sample fell (NaN: none)."""
    p = d.groupby([by, "Mp_kg"])["fell"].mean().unstack()
    return p.apply(lambda row: row.index[row.to_numpy() > 0].min() if (row > 0).any() else np.nan, axis=1)


def needed_torque(d: pd.DataFrame) -> pd.Series:
    """For each mass: the smallest torque limit of the map at which no sample fell."""
    p = d.groupby(["Mp_kg", "torque_limit_Nm"])["fell"].mean().unstack()
    return p.apply(lambda row: row.index[row.to_numpy() == 0].min() if (row == 0).any() else np.nan, axis=1)


def main(root="results") -> None:
    hw = pathlib.Path(root) / "hardware"
    pd.set_option("display.width", 200)
    print(pd.read_csv(hw / "summary.csv").iloc[:, :8].to_string(index=False))
    runs = sorted(p.stem.removeprefix("map_torque_") for p in hw.glob("map_torque_*.csv"))
    print("\ntorque limit per wheel [N m] that no sample falls with, by mass [kg]:")
    t = pd.DataFrame({r: needed_torque(pd.read_csv(hw / f"map_torque_{r}.csv")) for r in runs})
    print(t.iloc[sorted(set(range(0, len(t), 3)) | {len(t) - 1})].round(2).to_string())
    print("\nfirst falling mass [kg] by delay [periods of 1 ms] (rest of the envelope on):")
    f = pd.DataFrame({r: first_fall(pd.read_csv(hw / f"map_delay_{r}.csv"), "delay_steps") for r in runs})
    print(f.round(1).to_string())
    cases = pd.read_csv(hw / "paper_cases.csv")
    ideal = pd.read_csv(pathlib.Path(root) / "paper_cases.csv")
    m = cases.merge(ideal, on=["case", "controller", "gains"], suffixes=("", "_ideal"))
    cols = ["case", "controller", "gains", "fell_ideal", "fell", "rms_tracking_error_m_ideal",
            "rms_tracking_error_m", "saturated_fraction", "dtheta_vs_case1_deg_ideal",
            "dtheta_vs_case1_deg"]
    print("\nthe five cases, ideal against the envelope:")
    print(m[cols].round(4).to_string(index=False))


if __name__ == "__main__":
    main(*sys.argv[1:])
