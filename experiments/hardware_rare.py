"""Each controller's fall probability under realistic distributions of body mass, tilt bias and
tilt noise (issue 25, item 5), with 95 % intervals, down to probabilities plain Monte-Carlo
cannot resolve in the same time (``twsbr_jax.analysis.rare``).

The hardware study (``experiments/hardware_study.py``) fixes its envelope (5 N m per wheel, tilt
bias +0.5 deg, the MEMS IMU's noise, encoders, 1 ms of delay) and sweeps the mass over a grid.
Here the uncertain quantities are distributions instead (my choices, for a 3 kg body that carries
a payload):

* body mass ``Mp ~ LogNormal(median 5 kg, sigma 0.5)``: positive, 95 % within 1.9-13.3 kg, a
  heavy tail (1 in 10^4 above 32 kg);
* tilt bias ``bias_theta ~ Normal(0, 0.0044 rad)``: the envelope's 0.5 deg as a 2-sigma
  calibration and mounting error of either sign;
* tilt noise std ``noise_theta ~ LogNormal(median 0.001 rad, sigma 0.5)``: the envelope's
  value, a part-to-part and vibration spread of a factor 1.6 at 1 sigma; each simulation draws
  its own noise realisation (a fresh sample index) of every channel;
* the rest of the envelope as it is (torque limit 5 N m, 1 ms delay, the other channels'
  noise, the encoders' quantisation).

``--T 10`` s: every fall of the study's envelope runs happened before 4.4 s (docs/hardware.md).
Each run is ``twsbr fall-probability --method auto`` (a Monte-Carlo pilot, then Monte-Carlo or
cross-entropy importance sampling), ``--target-rel-width 0.3``, ``--budget 20000``, ``--batch
500``. Beside each estimate: what plain Monte-Carlo needs for the same width,
``(2 * 1.96 / 0.3)^2 (1 - p) / p`` simulations, and the hours that takes at the run's own rate.

Writes ``results/hardware_rare/``: ``<run>.json`` and ``<run>.png`` per run (resumable: a run
whose JSON exists is skipped unless ``--fresh``) and ``summary.csv``. Run:
``nice -n 10 python experiments/hardware_rare.py [--runs lqr_paper,...] [--T 10] [--budget 20000]
[--method subset]`` (a method other than auto: a cross-check, written as ``<run>_<method>.json``);
each run's equivalent command line is in its JSON (``command``).
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

MASS = (5.0, 0.5)  # LogNormal(median kg, sigma)
BIAS_STD = 0.0044  # rad
NOISE_THETA = (0.001, 0.5)  # LogNormal(median rad, sigma)


def plan_of(ctrl: str, gains: str, T: float):
    """The run's plan: the envelope with the three distributions."""
    from hardware_study import ENVELOPE

    import twsbr_jax as tj

    hw = ENVELOPE._replace(bias=ENVELOPE.bias._replace(theta=tj.Normal(0.0, BIAS_STD)),
                           noise=ENVELOPE.noise._replace(theta=tj.LogNormal(*NOISE_THETA)))
    return tj.plan_sweep(ctrl, tj.Space(plant=tj.PlantParams(Mp=tj.LogNormal(*MASS)), hardware=hw),
                         gains=gains, sim=tj.SimOptions(T=T))


def command(ctrl: str, gains: str, a) -> str:
    """The ``twsbr fall-probability`` command line of a run (the same plan and estimator)."""
    from hardware_study import ENVELOPE

    n = ENVELOPE.noise
    noise = " ".join(f"--sensor-noise {ch}={getattr(n, ch):g}" for ch in ("theta_dot", "v", "phi_dot", "X", "Y"))
    return (f"twsbr fall-probability --controller {ctrl} --gains {gains} --mp lognormal:{MASS[0]:g}:{MASS[1]:g} "
            f"--sensor-bias theta=normal:0:{BIAS_STD:g} --sensor-noise theta=lognormal:{NOISE_THETA[0]:g}:"
            f"{NOISE_THETA[1]:g} {noise} --sensor-quantum s=0.0006 --sensor-quantum phi=0.004 "
            f"--torque-limit 5 --delay-steps 1 --T {a.T:g} --method {a.method} --target-rel-width "
            f"{a.target_rel_width:g} --budget {a.budget} --batch {a.batch} --json --out results/hardware_rare/{ctrl}")


def main(argv=None) -> int:
    from hardware_study import RUNS

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default=",".join(r[2] for r in RUNS))
    ap.add_argument("--T", type=float, default=10.0)
    ap.add_argument("--budget", type=int, default=20000)
    ap.add_argument("--batch", type=int, default=500)
    ap.add_argument("--target-rel-width", type=float, default=0.3)
    ap.add_argument("--out", default=str(ROOT / "results" / "hardware_rare"))
    ap.add_argument("--method", default="auto",
                    help="auto (the study's runs) or mc, subset, ce: a cross-check, written as <run>_<method>")
    ap.add_argument("--fresh", action="store_true")
    a = ap.parse_args(argv)

    import jax
    import pandas as pd

    import twsbr_jax as tj
    from twsbr_jax.analysis.rare import RareSearch, fall_probability, needed_mc, save

    tj.configure_cpu()
    jax.config.update("jax_enable_x64", True)
    out = pathlib.Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    wanted = set(a.runs.split(","))
    rows = []
    for ctrl, gains, label in RUNS:
        if label not in wanted:
            continue
        label = label if a.method == "auto" else f"{label}_{a.method}"
        path = out / f"{label}.json"
        if path.exists() and not a.fresh:
            rec = json.loads(path.read_text())
        else:
            plan = plan_of(ctrl, gains, a.T)
            t0 = time.perf_counter()
            r = fall_probability(plan, RareSearch(method=a.method, budget=a.budget, batch=a.batch,
                                                               target_rel_width=a.target_rel_width),
                                 progress=sys.stderr.isatty())
            wall = time.perf_counter() - t0
            rec = save(r, plan, out / label)
            rec["wall_s"] = wall
            rate = r.simulations / wall
            need = needed_mc(r.p, a.target_rel_width) if r.converged else math.inf
            rec["mc_needed_simulations"] = None if math.isinf(need) else need
            rec["mc_needed_hours"] = None if math.isinf(need) else need / rate / 3600
            rec["simulations_per_s"] = rate
            rec["command"] = command(ctrl, gains.replace(str(ROOT) + "/", ""), a).replace(
                f"results/hardware_rare/{ctrl}", f"results/hardware_rare/{label}")
            rec["distributions"] = {"Mp_kg": f"lognormal:{MASS[0]:g}:{MASS[1]:g}",
                                    "bias_theta_rad": f"normal:0:{BIAS_STD:g}",
                                    "noise_theta_rad": f"lognormal:{NOISE_THETA[0]:g}:{NOISE_THETA[1]:g}"}
            rec["T_s"] = a.T
            for f in ("fall_probability.json", "fall_probability.png"):  # one flat pair per run
                (out / label / f).replace(out / f"{label}{pathlib.Path(f).suffix}")
            (out / label).rmdir()
            rec["files"] = [str(out / f"{label}.json"), str(out / f"{label}.png")]
            path.write_text(json.dumps(rec, indent=1, allow_nan=False) + "\n")
        print(f"{label}: p {rec['p']:.3g} [{rec['ci95'][0]:.3g}, {rec['ci95'][1]:.3g}] {rec['method']}, "
              f"{rec['simulations']} sims, {rec['wall_s']:.0f} s; {rec['statement']}", file=sys.stderr)
        rows.append(dict(run=label, p=rec["p"], ci95_lo=rec["ci95"][0], ci95_hi=rec["ci95"][1],
                         converged=rec["converged"], method=rec["method"], simulations=rec["simulations"],
                         wall_s=rec["wall_s"], mc_needed_simulations=rec["mc_needed_simulations"],
                         mc_needed_hours=rec["mc_needed_hours"]))
    name = "summary.csv" if a.method == "auto" else f"summary_{a.method}.csv"
    pd.DataFrame(rows).to_csv(out / name, index=False)
    print(pd.DataFrame(rows).to_string(index=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
