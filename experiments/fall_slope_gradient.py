"""The set's penalty gradient of a robust SMC design whose set points fall, with and without the
slope past the fall (``Robust(fall_slope=...)``) and with the set's gradient exact or truncated
(docs/robust-tuning.md, "A slope past the fall").

The design: ``results/robust_design_long``'s M = 44 kg (from the mean-tuned SMC), at its last
round's gains and scenario set (``round_006.npz``), the plan of ``experiments/robust_design.py``
at that run's sizes. For each setting: the penalty part of the loss at penalty 80 (the loss at
penalty 80 minus that at 0, so the tracking cost's own gradient drops out), its gradient in the
tuned coordinates (reverse mode) and, for the exact gradient, central differences of the penalty
along the normalised gradient at steps 1e-2, 1e-3, 1e-4.

Run: ``python experiments/fall_slope_gradient.py`` -> ``results/slope_check/gradient.json``
(a few minutes on two cores).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))
DESIGN = ROOT / "results" / "robust_design_long" / "smc-from-tuned" / "M44"
OUT = ROOT / "results" / "slope_check" / "gradient.json"
SETTINGS = [(False, 0.01), (True, 0.01), (True, 0.3), (False, 0.0), (True, 0.0)]  # (fall_slope, truncation [s])


def penalty_part(fall_slope: bool, truncation: float):
    """``f(z)``: the penalty part of the design's loss, and ``z`` (its last round's gains)."""
    import robust_design as rd

    from twsbr_jax.sim.batching import cast_tree
    from twsbr_jax.study.batch import batch_from_rows
    from twsbr_jax.tuning import rounds as R
    from twsbr_jax.tuning.loop import prepare_tuning
    from twsbr_jax.tuning.robust import check_robust

    a = argparse.Namespace(rounds=6, round_steps=20, truncation=truncation, search_seed=0, budget=256, T=10.0,
                           samples=8, fall_slope=fall_slope, train_mass=None, tracking_weight=1.0)
    plan = rd.design_plan(rd.FAMILIES["smc-from-tuned"], 44.0, a)  # a.fall_slope reaches Robust there
    prep, box = prepare_tuning(plan), check_robust(plan, build=True)
    with np.load(DESIGN / "round_006.npz") as f:
        z = {k[2:]: jnp.asarray(f[k]) for k in f.files if k.startswith("z_")}
        points = pd.DataFrame({k[4:]: f[k] for k in f.files if k.startswith("set_")})
    s = R.Scenarios(box, 1, len(points), prep.dtype)
    s.add(points)
    loss = R.make_robust_loss(plan, prep, box)
    params, scen = batch_from_rows(prep.table, prep.scenario, prep.dtype, prep.axes, plan.seed)
    train = (params, cast_tree(prep.nominal, prep.dtype), scen)
    batch = s.batch()
    f = jax.jit(lambda z_: loss(z_, 80.0, *train, *batch)[0] - loss(z_, 0.0, *train, *batch)[0])
    return f, {k: z[k] for k in prep.par.fields}, len(points)


def main() -> None:
    jax.config.update("jax_enable_x64", True)
    rows = []
    for fall_slope, truncation in SETTINGS:
        f, z, n = penalty_part(fall_slope, truncation)
        value, g = jax.value_and_grad(f)(z)
        norm = float(np.sqrt(sum(float(jnp.sum(x ** 2)) for x in g.values())))
        row = dict(fall_slope=fall_slope, truncation_s=truncation, set_points=n, penalty_part=float(value),
                   gradient_norm=norm, gradient={k: np.asarray(x).tolist() for k, x in g.items()})
        if truncation == 0 and norm > 0:
            fd = {}
            for h in (1e-2, 1e-3, 1e-4):
                up = {k: z[k] + h * g[k] / norm for k in z}
                dn = {k: z[k] - h * g[k] / norm for k in z}
                fd[f"{h:g}"] = (float(f(up)) - float(f(dn))) / (2 * h)
            row["central_differences_along_gradient"] = fd
        rows.append(row)
        print(json.dumps({k: v for k, v in row.items() if k != "gradient"}), flush=True)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(dict(design=str(DESIGN.relative_to(ROOT)), penalty=80.0, rows=rows), indent=1) + "\n")


if __name__ == "__main__":
    import twsbr_jax as tj

    tj.configure_cpu()  # an entry point: a host device per core and the XLA:CPU options
    main()
