"""The batched evaluation the analyses share: unit coordinates to column values, the box's bounds
as the gradient program takes them, a plan's requirements, a short run of table rows on the
sweep's slot program, and the gradient program in forward and reverse mode (the same values and
gradients, against central differences; the rule that picks the mode).

Covers: twsbr_jax.analysis.evaluator
"""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import twsbr_jax as tj
from twsbr_jax.analysis.evaluator import (
    FORWARD_DIMS,
    Evaluator,
    box_bounds,
    gradient_mode,
    plan_requirements,
    unit_values,
)
from twsbr_jax.analysis.inputs import plan_inputs
from twsbr_jax.model.params import PlantParams
from twsbr_jax.sim.sharding import local_devices
from twsbr_jax.study.axes import Uniform, Values
from twsbr_jax.study.box import Dim

DIMS = [Dim("Mp_kg", "lin", 1.0, 5.0), Dim("R_m", "log", 0.05, 0.2),
        Dim("delay_steps", "set", 0.0, 2.0, (0.0, 2.0))]


def test_unit_values_and_box_bounds():
    U = np.array([[0.0, 0.0, 0.1], [0.5, 1.0, 0.9]])
    v = unit_values(DIMS, U)
    assert v["Mp_kg"].tolist() == [1.0, 3.0] and v["delay_steps"].tolist() == [0.0, 2.0]
    assert v["R_m"] == pytest.approx([0.05, 0.2])
    lo, hi = box_bounds(DIMS)  # set dims left out, log dims as logarithms
    assert lo.tolist() == [1.0, math.log(0.05)] and hi.tolist() == [5.0, math.log(0.2)]


def _plan(**kw):
    return tj.plan_sweep("lqr", tj.Space(plant=PlantParams(Mp=Uniform(1.0, 3.0))),
                         sim=tj.SimOptions(T=0.2), **kw)


def test_plan_requirements_default_to_no_fall():
    plan, texts = plan_requirements(_plan())
    assert texts == ("no-fall",) and tuple(plan.requirements) == ("no-fall",)


@pytest.fixture(scope="module")
def box():
    """A tilt bound with a torque limit and the set of delays: the plan, its box, an evaluator on
    one device, 4 points of the box (their sets' values) and the box's bounds; the evaluator's
    tests share it, and with it their one-device programs."""
    space = tj.Space(plant=PlantParams(Mp=Uniform(2.0, 30.0)), scenario=tj.Scenario(theta0=Uniform(-0.05, 0.05)),
                     hardware=tj.Hardware(torque_limit=Uniform(3.0, 6.0), delay_steps=Values(0, 2)))
    plan = tj.plan_sweep("lqr", space, sim=tj.SimOptions(T=0.5), requirements=["always[0,end] abs_theta_deg<=2.5"])
    inp = plan_inputs(plan)
    dims = inp.box()
    ev = Evaluator(plan, inp.fixed, dims, devices=local_devices(1))
    U = jnp.asarray(np.random.default_rng(3).uniform(size=(4, len(dims))))
    sets = {d.column: jnp.asarray(d.to_values(np.asarray(U[:, j]))) for j, d in enumerate(dims) if d.kind == "set"}
    lo, hi = (jnp.asarray(b) for b in box_bounds(dims))
    return plan, inp, dims, ev, U, sets, lo, hi


def test_rows_run_in_chunks_with_every_metric_and_the_robustness(box):
    """(The gradient tests' evaluator, whose program of chunks of 2 on one device the test of two
    devices runs too.)"""
    ev = box[3]  # the columns not searched fixed; the searched ones given here
    rows = ev.rows(3, {"Mp_kg": np.array([1.0, 2.0, 3.0]), "theta0_rad": np.zeros(3),
                       "torque_limit_Nm": np.full(3, 6.0), "delay_steps": np.zeros(3)}, sample=np.arange(3))
    assert len(rows) == 3 and rows["Mp_kg"].tolist() == [1.0, 2.0, 3.0]
    seen = []
    out = ev.run(rows, 2, lambda df, start: seen.append((len(df), start)))
    assert seen == [(2, 0), (1, 2)] and len(out) == 3
    assert np.all(np.isfinite(out["robustness"])) and not out["fell"].any()


def test_two_devices_give_the_rows_and_gradients_of_one(box):
    """The evaluator's programs split over two devices (``shard_map``; the analyses' default on a
    two-core machine, where ``TWSBR_DEVICES`` is not set) give one device's rows bit for bit and
    its gradient to round-off (1e-12: the same arithmetic, fused per device)."""
    plan, inp, dims, one, U, sets, lo, hi = box
    two = Evaluator(plan, inp.fixed, dims, devices=local_devices(2))
    assert len(one.devices) == 1 and len(two.devices) == 2
    rows = one.rows(5, {"Mp_kg": np.linspace(2.0, 30.0, 5), "theta0_rad": np.linspace(-0.05, 0.05, 5),
                        "torque_limit_Nm": np.full(5, 3.0), "delay_steps": np.array([0.0, 2.0, 0.0, 2.0, 0.0])},
                    sample=np.arange(5))
    assert one.run(rows, 2).equals(two.run(rows, 2))  # in chunks of 2, the last one padded
    (s1, e1), g1 = one.gradient_program(dims, 4, 0.01, 100, mode="forward")(U, sets, lo, hi)
    (s2, e2), g2 = two.gradient_program(dims, 4, 0.01, 100, mode="forward")(U, sets, lo, hi)
    assert np.allclose(e1, e2, rtol=0.0, atol=1e-12) and np.allclose(g1, g2, rtol=1e-12, atol=1e-14)
    assert np.abs(np.asarray(g1)).max() > 0.0


def test_the_gradient_mode_is_forward_for_a_small_box_and_reverse_beyond():
    assert gradient_mode(DIMS) == "forward"  # two continuous dims; the set is not differentiated
    many = [Dim(f"x{i}", "lin", 0.0, 1.0) for i in range(FORWARD_DIMS + 1)]
    assert gradient_mode(many[:-1] + DIMS[2:]) == "forward" and gradient_mode(many) == "reverse"


def test_forward_and_reverse_gradients_agree_and_match_central_differences(box):
    """The gradient program in both modes on a tilt bound with a torque limit and the set of
    delays: the same exact robustness to 1e-12 (measured 3e-16: the two programs fuse the same
    arithmetic differently), the same gradient to 1e-10 relative (measured 4e-15),
    zero in the set's column; each continuous column's summed derivative against central
    differences of the sum of smooth robustness (h = 1e-5 in unit coordinates)."""
    _, _, dims, ev, U, sets, lo, hi = box
    n = len(U)
    (sf, ef), gf = ev.gradient_program(dims, n, 0.01, 100, mode="forward")(U, sets, lo, hi)
    rev = ev.gradient_program(dims, n, 0.01, 100, mode="reverse")
    (sr, er), gr = rev(U, sets, lo, hi)
    assert np.allclose(ef, er, rtol=0.0, atol=1e-12) and float(sf) == pytest.approx(float(sr), rel=1e-12)
    gf, gr = np.asarray(gf), np.asarray(gr)
    assert np.allclose(gf, gr, rtol=1e-10, atol=1e-12 * np.abs(gr).max())
    h = 1e-5
    for j, d in enumerate(dims):
        if d.kind == "set":
            assert np.all(gf[:, j] == 0.0)
            continue
        step = jnp.zeros_like(U).at[:, j].set(h)
        fd = (float(rev(U + step, sets, lo, hi)[0][0]) - float(rev(U - step, sets, lo, hi)[0][0])) / (2 * h)
        assert gf[:, j].sum() == pytest.approx(fd, rel=1e-4, abs=1e-7)
    assert np.abs(gf).max() > 1e-3  # the value depends on the box: a zero gradient would pass nothing
    with pytest.raises(ValueError, match="gradient mode"):
        ev.gradient_program(dims, n, 0.01, 100, mode="sideways")
