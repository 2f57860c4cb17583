"""Tests of the robust tuning's truncated gradient at the light end of the hardware box (0.5 kg,
two periods of delay, 4 N m, twice the envelope's noise, +0.5 deg of tilt bias), where the
SMC's loop is chaotic: the exact gradient of the set's robustness grows like exp(115 t) (1e49
after 1 s), the truncated one stays finite and small and its round makes progress; the
simulated values do not change.

Covers: twsbr_jax.sim.rollout, twsbr_jax.tuning.rounds, twsbr_jax.tuning.plan
"""

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

import twsbr_jax as tj
from twsbr_jax.model.params import PlantParams
from twsbr_jax.sim.batching import cast_tree
from twsbr_jax.sim.requirements import parse_requirements
from twsbr_jax.sim.rollout import Scenario, make_config, program_record, rollout
from twsbr_jax.study.axes import Uniform
from twsbr_jax.study.batch import batch_from_rows
from twsbr_jax.tuning import rounds as tr
from twsbr_jax.tuning.loop import loss_and_grad, prepare_tuning
from twsbr_jax.tuning.robust import check_robust

jax.config.update("jax_enable_x64", True)

NOISE = {"theta": 0.002, "theta_dot": 0.008, "v": 0.02, "phi_dot": 0.008, "X": 0.004, "Y": 0.004}
LIGHT = tj.Hardware(torque_limit=4.0, delay_steps=2.0, noise=tj.Channels(**NOISE), bias=tj.Channels(theta=0.0087),
                    quantum=tj.Channels(s=0.0006, phi=0.004))
BOX = tj.Space(plant=tj.PlantParams(Mp=Uniform(0.5, 1.0)), hardware=LIGHT)
REQ = "max_abs_theta_deg<=0.2"  # Table 2's SMC tilts about 0.26 deg at 0.5 kg in 1 s here


def light_plan(truncation: float):
    r = tj.Robust(BOX, requirements=(REQ,), rounds=1, round_steps=4, truncation=truncation,
                  search=tj.Search(method="cem", budget=8, population=8))
    return tj.plan_tuning("smc", tj.Space(plant=tj.PlantParams(Mp=3.0)), objective=r, sim=tj.SimOptions(T=1.0),
                          samples=1, evaluation=None)


def set_gradient(truncation: float, z_shift: float = 0.0):
    """The penalised loss, its set's worst robustness and the gradient at Table 2's gains (the
    ``c`` gains scaled by ``1 + z_shift``), the set the lightest point."""
    plan = light_plan(truncation)
    prep = prepare_tuning(plan)
    box = check_robust(plan, build=True)
    s = tr.Scenarios(box, 1, 1, prep.dtype)
    s.add(pd.DataFrame({"Mp_kg": [0.5]}))
    params, scen = batch_from_rows(prep.table, prep.scenario, prep.dtype, prep.axes, plan.seed)
    args = (jnp.asarray(10.0), params, cast_tree(prep.nominal, prep.dtype), scen, *s.batch())
    loss = tr.make_robust_loss(plan, prep, box)
    z = prep.par.initial_z()
    (value, (_, worst, _)), grad = jax.jit(loss_and_grad(loss, "forward"))(z, *args)  # the set as arguments
    return float(value), float(worst), np.concatenate([np.ravel(g) for g in jax.tree_util.tree_leaves(grad)])


@pytest.fixture(scope="module")
def exact_and_truncated():
    return set_gradient(0.0), set_gradient(0.01)


def test_the_exact_gradient_blows_up_and_the_truncated_one_does_not(exact_and_truncated):
    (v0, w0, g0), (v1, w1, g1) = exact_and_truncated
    # the same values but for rounding, which this chaotic loop amplifies to ~1e-3 in 1 s
    assert abs(w0 - w1) < 0.02 and abs(v0 - v1) < 0.02 * abs(v0)
    assert w0 < 0  # the set is violated: its gradient acts
    assert np.max(np.abs(g0)) > 1e30  # the chaotic loop's exact sensitivity
    assert np.all(np.isfinite(g1)) and 0 < np.max(np.abs(g1)) < 1e4


def test_a_truncated_round_makes_progress_at_the_light_end(tmp_path):
    r = tj.tune_robust(light_plan(0.01), out=tmp_path)
    rows = r.rounds
    assert rows["nonfinite_grads"].iloc[-1] == 0
    assert rows["loss"].iloc[1] < rows["loss"].iloc[0]  # the same set, a lower penalised loss
    assert rows["set_robustness"].iloc[1] > rows["set_robustness"].iloc[0]


def test_truncation_keeps_a_regular_loop_s_values_and_one_block_is_the_exact_gradient():
    # a horizon of 500 periods: the loop's regularity, not its length, is under test
    reqs = parse_requirements(("max_abs_theta_deg<=2",), 0.5)
    one = lambda x: cast_tree(x, jnp.float64)

    def run(every):
        cfg = make_config(0.5, requirements=reqs, temperature=0.01, truncate_every=every)

        def f(mp):
            p = PlantParams(Mp=mp)._replace(**{k: jnp.float64(v) for k, v in PlantParams()._asdict().items()
                                               if k != "Mp"})
            return rollout(tj.LQR, cfg, one(tj.LQR.default_gains()), p, one(PlantParams()), one(Scenario()))[0]

        # one program for the values and the gradient (truncation cuts only the gradient's
        # path: the values of this program are the simulated ones)
        soft = lambda mp: (lambda m: (m.robustness.soft, m))(f(mp))
        (_, m), g = jax.jit(jax.value_and_grad(soft, has_aux=True))(jnp.float64(3.0))
        return m, float(g)

    (m0, g0), (m1, g1), (m2, g2) = run(0), run(500), run(50)
    for a, b in ((m0, m1), (m0, m2)):
        assert np.allclose(np.asarray(a.robustness.soft), np.asarray(b.robustness.soft), rtol=1e-12)
        assert np.allclose(np.asarray(a.rms_tracking_error_m), np.asarray(b.rms_tracking_error_m), rtol=1e-12)
    assert g1 == pytest.approx(g0, rel=1e-10)  # one block from the fixed start: nothing cut
    assert g2 != pytest.approx(g0, rel=1e-3)  # ten blocks: a truncated gradient


def test_truncation_is_checked_and_recorded_only_where_set():
    with pytest.raises(ValueError, match="truncation"):
        tj.Robust(BOX, truncation=-1.0)
    assert "truncation" not in tj.Robust(BOX).to_dict()  # older plans keep their fingerprint
    assert tj.Robust(BOX, truncation=0.05).to_dict()["truncation"] == 0.05
    assert tr.truncation_steps(0.05, 1e-3) == 50 and tr.truncation_steps(0.0, 1e-3) == 0
    assert "truncate_every" not in program_record(make_config(1.0))


def test_gains_that_meet_the_box_are_still_tuned_for_a_round(tmp_path):
    r = tj.Robust(BOX, requirements=("max_abs_theta_deg<=5",), rounds=2, round_steps=2, truncation=0.01,
                  search=tj.Search(method="cem", budget=8, population=8))
    plan = tj.plan_tuning("smc", tj.Space(plant=tj.PlantParams(Mp=3.0)), objective=r, sim=tj.SimOptions(T=1.0),
                          samples=1, evaluation=None)
    rows = tj.tune_robust(plan, out=tmp_path).rounds
    assert rows["search_robustness"].iloc[0] >= 0 and not rows["converged"].iloc[0]  # met, yet not done
    assert len(rows) >= 2 and rows["tracking_cost"].iloc[1] <= rows["tracking_cost"].iloc[0]
