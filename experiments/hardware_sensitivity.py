"""Which uncertainty drives each controller's falls in the hardware study (issue 25, item 5).

The hardware study's envelope (``experiments/hardware_study.py``'s ``ENVELOPE``) made into
distributions, as ``experiments/hardware_worst.py`` makes it a box, over the study's mass range:

* body mass ``Mp`` uniform on [0.5, 100] kg (the study's mass axis);
* tilt bias ``bias_theta`` uniform on [-0.0087, +0.0087] rad (0.5 deg of either sign);
* each sensor-noise std uniform on [0.5x, 2x] the envelope's, independently (tilt, tilt rate,
  speed, yaw rate, X, Y);
* torque limit uniform on 4-6 N m per wheel; one period of delay (the envelope's; a set of
  delays is not a distribution); the encoders' quantisation as the envelope's;
* the noise realisation itself one grouped input (``noise_key``, ``--noise grouped``).

For each run of the study's ``RUNS``: Sobol' first-order and total indices with bootstrap 95 %
intervals (``twsbr_jax.analysis.sensitivity``, N (D + 2) simulations, D = 10) of the no-fall
robustness (the tilt margin; a fall is negative) and, from the same simulations, of the fall
indicator (the fall probability's sensitivity). Horizon ``--T 10`` s, as hardware_worst.py's:
every fall of the study's envelope runs happened before 4.4 s.

Two stages: ``full``, the mass over the study's whole range, where the fall is mostly a mass
threshold; then ``boundary``, the mass uniform over the band where both outcomes occurred in the
first stage (from the 2nd percentile of the fallen points' masses to the 98th of the survivors'):
which hardware uncertainty moves each controller's fall boundary.

Writes ``results/hardware_sensitivity/``: ``<run>_<stage>.json`` (the full result, resumable: a
file that exists is kept unless ``--fresh``), ``indices.csv`` (a row per run, stage, output and
input) and ``<run>_<stage>.png`` (the bars). Run: ``python experiments/hardware_sensitivity.py [--runs lqr_paper,...]
[--samples 1024] [--T 10] [--fresh]``.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

BIAS = 0.0087
NOISE = {"theta": 0.001, "theta_dot": 0.004, "v": 0.01, "phi_dot": 0.004, "X": 0.002, "Y": 0.002}
MASS = (0.5, 100.0)
RUNS = (("lqr", "paper", "lqr_paper"), ("lqr", "nominal", "lqr_nominal"),
        ("smc", "paper", "smc_paper"), ("smc", str(ROOT / "results" / "tune_smc" / "tuned_gains.json"), "smc_tuned"),
        ("pid", "search", "pid_search"))


def space(mass=MASS):
    import twsbr_jax as tj
    from twsbr_jax.study.axes import Uniform

    hw = tj.Hardware(torque_limit=Uniform(4.0, 6.0), delay_steps=1.0,
                     noise=tj.Channels(**{ch: Uniform(0.5 * s, 2.0 * s) for ch, s in NOISE.items()}),
                     bias=tj.Channels(theta=Uniform(-BIAS, BIAS)), quantum=tj.Channels(s=0.0006, phi=0.004))
    return tj.Space(plant=tj.PlantParams(Mp=Uniform(*mass)), hardware=hw)


def fall_band(points) -> tuple[float, float] | None:
    """The masses where both outcomes occurred: the 2nd percentile of the fallen points' masses
    to the 98th of the survivors' (None when nothing, or everything, fell)."""
    import numpy as np

    fell = points["fell"].to_numpy() > 0.5
    if fell.all() or not fell.any():
        return None
    lo = float(np.quantile(points["Mp_kg"][fell], 0.02))
    hi = float(np.quantile(points["Mp_kg"][~fell], 0.98))
    if not lo < hi:  # a sharp boundary: 2 % of the range about it
        mid = 0.5 * (lo + hi)
        lo, hi = mid - 0.01 * (MASS[1] - MASS[0]), mid + 0.01 * (MASS[1] - MASS[0])
    return max(lo, MASS[0]), min(hi, MASS[1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default=",".join(r[2] for r in RUNS))
    ap.add_argument("--samples", type=int, default=1024)
    ap.add_argument("--T", type=float, default=10.0)
    ap.add_argument("--batch", type=int, default=2048)
    ap.add_argument("--out", default=str(ROOT / "results" / "hardware_sensitivity"))
    ap.add_argument("--fresh", action="store_true")
    a = ap.parse_args(argv)

    import twsbr_jax as tj

    tj.configure_cpu()
    import jax

    jax.config.update("jax_enable_x64", True)
    import pandas as pd

    from twsbr_jax.analysis.sensitivity import Sobol, sensitivity
    from twsbr_jax.viz.analysis import sensitivity_figure

    out = pathlib.Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    wanted = a.runs.split(",")
    rows = []
    def analyse(ctrl, gains, label, stage, mass):
        path = out / f"{label}_{stage}.json"
        if path.exists() and not a.fresh:
            print(f"{label} {stage}: {path} exists, kept (--fresh reruns it)", flush=True)
            return json.loads(path.read_text())
        t0 = time.perf_counter()
        plan = tj.plan_sweep(ctrl, space(mass), gains=gains, sim=tj.SimOptions(T=a.T))
        r = sensitivity(plan, "robustness", Sobol(samples=a.samples, batch=a.batch, noise="grouped"),
                        also=("fell",), progress=True)
        rec = dict(r.to_json(), run=label, stage=stage, mass_kg=list(mass), controller=ctrl,
                   gains=gains if not gains.endswith(".json") else str(pathlib.Path(gains).relative_to(ROOT)),
                   T=a.T, requirements=["no-fall"], fall_band_kg=fall_band(r.points),
                   argv=["python", *sys.argv])
        path.write_text(json.dumps(rec, indent=1, allow_nan=False) + "\n")
        sensitivity_figure(list(r.inputs), r.S1, r.ST, r.S1_conf, r.ST_conf, r.dgsm and r.dgsm["bound"],
                           f"{label}, Mp {mass[0]:.3g}-{mass[1]:.3g} kg: no-fall robustness, N = {a.samples} "
                           f"(fell in {100 * r.fell_share:.1f} %)").savefig(out / f"{label}_{stage}.png", dpi=110)
        print(f"{label} {stage}: {r.simulations} simulations, fell {100 * r.fell_share:.1f} %, "
              f"{time.perf_counter() - t0:.0f} s", flush=True)
        return rec

    for ctrl, gains, label in RUNS:
        if label not in wanted:
            continue
        recs = [analyse(ctrl, gains, label, "full", MASS)]
        band = recs[0]["fall_band_kg"]
        if band is not None:
            recs.append(analyse(ctrl, gains, label, "boundary", tuple(band)))
        for rec in recs:
            for output, est in (("robustness", rec), ("fell", (rec.get("also") or {}).get("fell", {}))):
                for col in rec["inputs"]:
                    base = {"run": label, "stage": rec["stage"], "Mp_lo_kg": rec["mass_kg"][0],
                            "Mp_hi_kg": rec["mass_kg"][1], "output": output, "input": col,
                            "fell_share": rec["fell_share"], "simulations": rec["simulations"]}
                    if "S1" not in est:
                        rows.append({**base, "note": est.get("error", "")})
                        continue
                    rows.append({**base, "S1": est["S1"][col], "S1_conf": est["S1_conf"][col],
                                 "ST": est["ST"][col], "ST_conf": est["ST_conf"][col], "note": ""})
    table = pd.DataFrame(rows)
    table.to_csv(out / "indices.csv", index=False, float_format="%.6g")
    fell = table[(table["output"] == "fell") & table["ST"].notna()] if "ST" in table else table.iloc[:0]
    for (label, stage), g in fell.groupby(["run", "stage"], sort=False):
        top = g.sort_values("ST", ascending=False).head(4)
        print(f"{label} {stage} (Mp {g['Mp_lo_kg'].iloc[0]:.3g}-{g['Mp_hi_kg'].iloc[0]:.3g} kg, fell "
              f"{100 * g['fell_share'].iloc[0]:.1f} %): "
              + ", ".join(f"{r.input} ST {r.ST:.3f} +- {r.ST_conf:.3f}" for r in top.itertuples()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
