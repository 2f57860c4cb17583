"""Random search for a stabilising PID gain set on the linearised loop (docs/model.md §6).

The paper's PID gains do not stabilise the structure of ``twsbr_jax/control/pid.py`` at
3 kg (README, "Model choices"). This search finds a set that does, in a documented way:

* candidates: 20,000 gain sets drawn with ``jax.random`` (seed 0), magnitudes log-uniform, with
  the signs the loop structure needs (speed and tilt negative, heading positive, as in the
  paper's LQR read as a PID), ranges below;
* the tilt loop is a PD (``Ki_2 = 0``, see the comment in ``main``);
* score: the worst stability margin ``-max Re(lambda)`` of the continuous closed loop linearised
  at upright over Mp in {3, 6, 10} kg, among candidates whose digital loop (dt = 1 ms) is stable
  at every Mp in {1, 3, 6, 10, 50} kg;
* the best candidate is checked by simulation of the paper's case 1 and written to
  ``twsbr_jax/data/pid_search.json`` (the gain set named ``search``).

Run: ``python experiments/pid_gain_search.py``.
"""

from __future__ import annotations

import json
import pathlib

import jax
import jax.numpy as jnp

import twsbr_jax as tj
from twsbr_jax.control.linear import linear_stability
from twsbr_jax.control.pid import PIDGains
from twsbr_jax.model.params import PlantParams

OUT = pathlib.Path(__file__).resolve().parents[1] / "twsbr_jax" / "data" / "pid_search.json"
N = 20_000
# (low, high) magnitude ranges and signs for kp, ki, kd of (speed, tilt, heading)
KP = ((1.0, 200.0, -1), (10.0, 1000.0, -1), (0.5, 50.0, +1))
KI = ((0.1, 100.0, -1), (0.01, 100.0, -1), (0.01, 10.0, +1))  # tilt Ki is then set to 0, below
KD = ((0.01, 20.0, -1), (0.5, 100.0, -1), (0.05, 10.0, +1))
SCORE_MP = (3.0, 6.0, 10.0)
DIGITAL_MP = (1.0, 3.0, 6.0, 10.0, 50.0)


def draw(key, spec):
    lo = jnp.log(jnp.asarray([s[0] for s in spec]))
    hi = jnp.log(jnp.asarray([s[1] for s in spec]))
    sign = jnp.asarray([s[2] for s in spec], float)
    u = jax.random.uniform(key, (N, 3))
    return sign * jnp.exp(lo + u * (hi - lo))


def main():
    k1, k2, k3 = jax.random.split(jax.random.PRNGKey(0), 3)
    # The tilt loop is searched as a PD (Ki_2 = 0): with an integral in both the speed and the tilt
    # loop the equilibrium is a line (see twsbr_jax/control/linear.py), so neither integral is unique.
    ki = draw(k2, KI).at[:, 1].set(0.0)
    gains = PIDGains(kp=draw(k1, KP), ki=ki, kd=draw(k3, KD), n_filter=jnp.full(N, 100.0))

    def stab(g, mp):
        return linear_stability(tj.PID, g, PlantParams(Mp=mp), PlantParams(), 1e-3)

    per = jax.jit(jax.vmap(stab, in_axes=(0, None)))
    margins = jnp.stack([-per(gains, mp).max_real for mp in SCORE_MP]).min(axis=0)
    digital = jnp.stack([per(gains, mp).stable_digital for mp in DIGITAL_MP]).all(axis=0)
    score = jnp.where(digital, margins, -jnp.inf)
    best = int(jnp.argmax(score))
    g = jax.tree_util.tree_map(lambda x: x[best], gains)
    print(f"candidates {N}, digitally stable {int(digital.sum())}, linearly stable at 3/6/10 kg "
          f"{int((margins > 0).sum())}; best margin {float(score[best]):.4f} 1/s")
    m, _ = tj.simulate(tj.PID, g, T=150.0)
    print(f"case 1 check: fell={bool(m.fell)} rms={float(m.rms_tracking_error_m):.4f} m "
          f"max|theta|={float(m.max_abs_theta_deg):.3f} deg")
    doc = {
        "controller": "pid",
        "name": "search",
        "note": "found by experiments/pid_gain_search.py (random search on the linearised loop)",
        "margin_per_s": float(score[best]),
        "gains": {k: jnp.asarray(v).tolist() for k, v in g._asdict().items()},
    }
    OUT.write_text(json.dumps(doc, indent=2) + "\n")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    tj.configure_cpu()  # a JAX host device per core and the XLA:CPU options, as the CLI does
    jax.config.update("jax_enable_x64", True)
    main()
