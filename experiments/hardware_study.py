"""The paper's robustness conclusions under a plausible hardware envelope (docs/model.md §12).

The paper's robot has unlimited motor torque, perfect sensors and no delay. This study repeats
its five cases and the mass sweep with the envelope below, for every controller and gain set
(the tuned SMC included), and maps the fall probability over body mass x torque limit and body
mass x delay. Each sample with sensor noise is one noise realisation; fall probabilities are
shares of ``REPLICATES`` realisations per grid point.

The envelope (``ENVELOPE``), for a 3 kg body on 0.2 m wheels:

* torque limit 5 N m per wheel: a geared 24 V DC or hub motor of this size class (a stall torque
  of a few N m at the wheel); the paper's own runs ask for up to 6 N m (LQR) and 100 N m (SMC)
  at the start;
* IMU of a current MEMS part (ICM-20948 / BMI088 class) fused into a tilt estimate: tilt noise
  0.001 rad (0.06 deg) and bias 0.0087 rad (0.5 deg: calibration and mounting), gyro noise
  0.004 rad/s on the tilt and yaw rates (0.01 deg/s/sqrt(Hz) over a 500 Hz band);
* wheel encoders of 1,000 counts per revolution: 0.6 mm of travel and 0.004 rad of heading per
  count; speed from the encoders with 0.01 m/s of noise; position (odometry) 2 mm of noise;
* one control period (1 ms) of delay between measurement and torque.

Writes ``results/hardware/``: ``paper_cases.csv`` and ``case{1..5}.png`` (the five cases under
the envelope), ``mass.csv`` (ideal and envelope mass sweeps), ``mass_fall_probability.png``,
``map_torque_<run>.csv|png``, ``map_delay_<run>.csv|png`` and ``summary.csv``. The sweeps are
resumable. Run: ``python experiments/hardware_study.py [--out results] [--T 150]``.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import jax
import numpy as np
import pandas as pd
from matplotlib.figure import Figure

import twsbr_jax as tj
from twsbr_jax.control.gainsets import load_gains
from twsbr_jax.io import provenance as _provenance
from twsbr_jax.sim.rollout import Scenario
from twsbr_jax.study.axes import Grid
from twsbr_jax.study.cases import DEFAULT_RUNS, PAPER_CASES, run_cases
from twsbr_jax.study.maps import fall_probability_map
from twsbr_jax.viz.plots import case_figure

ROOT = pathlib.Path(__file__).resolve().parents[1]
TUNED = ROOT / "results" / "tune_smc" / "tuned_gains.json"
ENVELOPE = tj.Hardware(
    torque_limit=5.0, delay_steps=1.0,
    noise=tj.Channels(theta=0.001, theta_dot=0.004, v=0.01, phi_dot=0.004, X=0.002, Y=0.002),
    bias=tj.Channels(theta=0.0087),
    quantum=tj.Channels(s=0.0006, phi=0.004),
)
# (controller, gain set, label): Table 2's LQR and SMC, the tuned SMC, the stabilising PID, the
# LQR designed on the nominal model (Table 2's PID falls even on ideal hardware)
RUNS = (("lqr", "paper", "lqr_paper"), ("lqr", "nominal", "lqr_nominal"),
        ("smc", "paper", "smc_paper"), ("smc", str(TUNED), "smc_tuned"),
        ("pid", "search", "pid_search"))
REPLICATES = 8
MASSES = Grid(0.5, 100.0, 48)




def _record(settings: dict) -> dict:
    """The provenance of a table this script writes (its sweeps carry their own)."""
    return _provenance.collect("hardware_study", settings, invocation={"argv": ["python", *sys.argv]})


def paper_cases(out: pathlib.Path, T: float) -> pd.DataFrame:
    _, tuned = load_gains(TUNED, "smc")
    plant_params, scenario = tj.PlantParams(), Scenario(hardware=ENVELOPE)
    runs = list(DEFAULT_RUNS) + [("smc", "tuned")]
    df, trajs = run_cases(runs, sim=tj.SimOptions(T=T), record_every=50, scenario=scenario, plant_params=plant_params,
                          extra_gains={("smc", "tuned"): tuned}, progress=True)
    _provenance.write_csv(df, out / "paper_cases.csv", _record({
        "T": T, "dt": 1e-3, "dtype": "float64", "plant": "paper", "envelope": ENVELOPE._asdict(),
        "runs": [list(r) for r in runs], "tuned_gains": tuned._asdict(),
        "plant_params": plant_params._asdict(), "scenario": scenario}), "%.10g")
    a = scenario.kinematic.a
    for i, c in enumerate(PAPER_CASES):
        case_figure(i, trajs, a, title=f"Case {c.number} under the hardware envelope: Mp = {c.Mp:g} kg, "
                                       f"disturbance {c.disturbance:g} N m").savefig(
            out / f"case{c.number}.png", dpi=110)
    return df


def sweeps(out: pathlib.Path, T: float) -> dict:
    sim, execution = tj.SimOptions(T=T), tj.Execution(chunk=512)

    def sweep(ctrl, gains, out, mp, hardware=None, samples=1):
        plan = tj.plan_sweep(ctrl, tj.Space(plant=tj.PlantParams(Mp=mp), hardware=hardware),
                             gains=gains, samples=samples, seed=0, sim=sim)
        # fresh: this script regenerates results/, whatever the files held before
        return tj.sweep(plan, out=out, execution=execution, progress=True, fresh=True)

    frames, maps = [], {}
    for ctrl, gains, label in RUNS:
        ideal = sweep(ctrl, gains, out / f"mass_{label}_ideal.csv", MASSES)
        hw = sweep(ctrl, gains, out / f"mass_{label}_envelope.csv", MASSES, ENVELOPE, REPLICATES)
        frames += [ideal.assign(setting="ideal", run=label), hw.assign(setting="envelope", run=label)]
        torque = ENVELOPE._replace(torque_limit=Grid(0.5, 12.0, 24))
        maps[("torque", label)] = sweep(ctrl, gains, out / f"map_torque_{label}.csv",
                                        Grid(0.5, 100.0, 24), torque, 4)
        delay = ENVELOPE._replace(delay_steps=Grid(0.0, 60.0, 16))  # 0 to 60 ms in steps of 4
        maps[("delay", label)] = sweep(ctrl, gains, out / f"map_delay_{label}.csv",
                                       Grid(0.5, 100.0, 24), delay, 4)
    mass = pd.concat(frames, ignore_index=True)
    keep = ["run", "setting", "sample", "Mp_kg", "fell", "fell_at_s", "rms_tracking_error_m",
            "max_abs_theta_deg", "peak_torque_Nm", "saturated_fraction", "dt_too_coarse"]
    parts = {}
    for p in sorted(out.glob("mass_*_*.csv")):
        parts[p.name] = _provenance.read(p)  # each sweep's own record, kept in mass.csv's
        p.unlink()  # joined into mass.csv
        _provenance.sidecar_path(p).unlink()
    _provenance.write_csv(mass[keep], out / "mass.csv", _record({"sweeps": parts}), "%.10g")
    return {"mass": mass, **maps}


def mass_figure(mass: pd.DataFrame, path) -> None:
    fig = Figure(figsize=(12, 4.8))
    ax = fig.subplots(1, 2)
    colors = dict(zip([r[2] for r in RUNS], ("tab:blue", "tab:cyan", "tab:red", "tab:purple", "tab:green")))
    for label, g in mass.groupby("run", sort=False):
        for setting, ls in (("ideal", "--"), ("envelope", "-")):
            d = g[g.setting == setting]
            p = d.groupby("Mp_kg")["fell"].mean()
            ax[0].plot(p.index, p.to_numpy(), ls, color=colors[label], label=f"{label} ({setting})")
            ok = d[~d.fell].groupby("Mp_kg")["rms_tracking_error_m"].mean()
            ax[1].plot(ok.index, ok.to_numpy(), ls, color=colors[label])
    ax[0].set(xlabel="body mass Mp [kg]", ylabel="fall probability", xscale="log",
              title=f"falls over mass (envelope: {REPLICATES} noise realisations per mass)")
    ax[1].set(xlabel="body mass Mp [kg]", ylabel="RMS tracking error of survivors [m]", xscale="log",
              yscale="log", title="tracking of the survivors")
    for a in ax:
        a.grid(alpha=0.3, which="both")
    ax[0].legend(fontsize=7, ncol=2)
    fig.suptitle("Ideal hardware (dashed) against the envelope (solid): 5 N m per wheel, MEMS IMU, "
                 "1,000-count encoders, 1 ms delay")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def summary(mass: pd.DataFrame, maps: dict) -> pd.DataFrame:
    rows = []
    for (label, setting), d in mass.groupby(["run", "setting"], sort=False):
        p = d.groupby("Mp_kg")["fell"].mean()
        never = p[p == 0.0].index
        first = p[p > 0.0].index
        rows.append({"run": label, "setting": setting, "samples": len(d),
                     "fall_probability": float(d.fell.mean()),
                     "first_mass_with_a_fall_kg": float(first.min()) if len(first) else np.nan,
                     "masses_never_fell": f"{len(never)}/{len(p)}",
                     "mean_rms_tracking_error_survivors_m": float(d[~d.fell].rms_tracking_error_m.mean()),
                     "mean_saturated_fraction": float(d.saturated_fraction.mean())})
    # per map: the column, the summary's name and which end of the safe values it reports
    kinds = {"torque": ("torque_limit_Nm", "smallest_limit_never_fell_Nm", min),
             "delay": ("delay_steps", "largest_delay_never_fell", max)}
    for kind in kinds:
        col, name, end = kinds[kind]
        for (k, label), d in maps.items():
            if k != kind:
                continue
            p = d.groupby(col)["fell"].mean()
            safe = p[p == 0].index
            rows.append({"run": label, "setting": f"{kind} map",
                         name: float(end(safe)) if len(safe) else np.nan,
                         "fall_probability": float(d.fell.mean()), "samples": len(d)})
    return pd.DataFrame(rows)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results")
    ap.add_argument("--T", type=float, default=150.0)
    args = ap.parse_args(argv)
    out = pathlib.Path(args.out) / "hardware"
    out.mkdir(parents=True, exist_ok=True)
    cases = paper_cases(out, args.T)
    print(cases[["case", "controller", "gains", "fell", "rms_tracking_error_m", "max_abs_theta_deg",
                 "peak_torque_Nm", "saturated_fraction"]].to_string(index=False))
    res = sweeps(out, args.T)
    mass = res.pop("mass")
    mass_figure(mass, out / "mass_fall_probability.png")
    for (kind, label), d in res.items():
        what = "torque limit" if kind == "torque" else "delay"
        fall_probability_map(d, "Mp_kg", "torque_limit_Nm" if kind == "torque" else "delay_steps",
                             title=f"{label}: fall probability over mass x {what} (rest of the envelope on)"
                             ).savefig(out / f"map_{kind}_{label}.png", dpi=110)
    s = summary(mass, res)
    _provenance.write_csv(s, out / "summary.csv", _record({
        "from": ["mass.csv"] + [f"map_{kind}_{label}.csv" for kind, label in res]}), "%.6g")
    print(s.to_string(index=False))
    print(f"wrote {out}/", file=sys.stderr)


if __name__ == "__main__":
    tj.configure_cpu()  # a JAX host device per core and the XLA:CPU options, as the CLI does
    jax.config.update("jax_enable_x64", True)
    main()
