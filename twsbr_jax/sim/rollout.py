"""The digital closed loop (docs/model.md §5): one ``lax.scan`` per sample, vmapped over samples.

At ``t_k = k dt``: (1) reference and kinematic controller (eq. 9) on the state at ``t_k``;
(2) controller -> ``C_theta, C_phi``; (3) one RK4 step of the plant with the inputs and the
disturbance (sampled at ``t_k``) held; (4) ``s_d += v_d dt``, ``phi_d += w_d dt``; the
controller's internal state advances by forward Euler.

A sample whose ``|theta|`` exceeds ``theta_fall`` or whose state goes non-finite (or beyond
``divergence_bound``) is flagged and frozen: its carry stops changing, the others run on. The
frozen carry always holds finite values (the bad step is discarded), so it cannot poison
gradients or the rest of the batch.

The pieces: :func:`step` advances one period, :func:`advance` runs ``n`` of them (one scan, or
rematerialised blocks for reverse-mode gradients), :func:`rollout` records a decimated trajectory
when asked and returns the metrics; :func:`simulate_batch` is the compiled program of a batch,
:func:`simulate` the single-robot entry point. The forward engine of sweeps, a pool of samples on
a fixed number of lanes, is :func:`twsbr_jax.sim.slots.run_slots`; the pytrees of a batch, and
what its samples share, are :mod:`twsbr_jax.sim.batching`'s. The step runs the fast forms of
``twsbr_jax.fast`` (the paper plant's RK4 written out, the vectorisable sin/cos, the gains split
into scalars), each equal to the readable model to round-off.
"""

from __future__ import annotations

import functools
import math
from typing import TYPE_CHECKING, Any, Callable, Generic, NamedTuple

import jax
import jax.numpy as jnp
from jax.typing import DTypeLike

if TYPE_CHECKING:
    import pandas as pd

from twsbr_jax.control.base import Controller, Gains, Observation
from twsbr_jax.core import validate
from twsbr_jax.core.integrators import rk4
from twsbr_jax.core.types import ArrayLeaf, Batch, BoolSeries, LeafT, Series
from twsbr_jax.fast.loop import reference_and_rate as _fast_reference_and_rate
from twsbr_jax.fast.loop import split_leaves
from twsbr_jax.fast.rk4 import paper_rk4
from twsbr_jax.model.disturbance import DisturbanceSignal, check_window, signal_at
from twsbr_jax.model.hardware import (
    CHANNEL_UNITS,
    Hardware,
    MotorState,
    actuate,
    delayed,
    measure,
    motor_state,
    program_settings,
    remember,
)
from twsbr_jax.model.kinematic import KinematicGains, kinematic_law_and_rate, tracking_error
from twsbr_jax.model.nonlinear import linearise
from twsbr_jax.model.params import Coefficients, PlantParams, paper_coefficients
from twsbr_jax.model.plant import Inputs, RobotState, check_plant, get_plant, wheel_torques
from twsbr_jax.model.reference import (
    Figure8,
    Path,
    reference,
    reference_and_rate,
    start_heading,
)
from twsbr_jax.sim.batching import broadcast_tree, cast_tree, sample_axes
from twsbr_jax.sim.metrics import MetricAcc, Metrics, finalize, init_acc, update_acc
from twsbr_jax.sim.requirements import Signals, finalize_req, init_req, update_req


class Scenario(NamedTuple, Generic[LeafT]):
    """Traced scenario values (docs/model.md §3, §7, §8); batchable like any pytree. Each value
    is a float or a ``LeafT``, as in ``PlantParams``."""

    trajectory: Path[LeafT] = Figure8()  # a path of reference.py: Figure8, Circle, Line or Waypoints
    kinematic: KinematicGains = KinematicGains()
    disturbance: float | LeafT = 0.0  # pulse amplitude u_d [N m]
    disturbance_start: float | LeafT = 10.0  # [s]
    disturbance_duration: float | LeafT = 1.0  # [s]
    theta_fall: float | LeafT = math.pi / 2  # fall threshold on |theta| [rad]
    divergence_bound: float | LeafT = 1e6  # any state or torque beyond this counts as non-finite
    theta0: float | LeafT = 0.0  # initial tilt [rad] (docs/model.md §12.1)
    heading0: float | LeafT = 0.0  # initial heading error [rad]
    offset_x: float | LeafT = 0.0  # initial offset of the tracked point from the reference [m]
    offset_y: float | LeafT = 0.0  # [m]
    hardware: Hardware[LeafT] = Hardware()  # sensors, delay, actuators: used when SimConfig.hardware
    # u_d as a signal of K control points (docs/model.md §5.1), added to the pulse; None: none
    # (the program is then the one without signals)
    disturbance_signal: DisturbanceSignal | None = None


class SimConfig(NamedTuple):
    """Static choices: changing one compiles a new program."""

    dt: float = 1e-3  # control period and RK4 step [s]
    n_steps: int = 150_000  # round(T / dt)
    record_every: int = 0  # record the state every this many steps (0: no trajectory)
    plant: str = "paper"  # "paper" or "nonlinear" (plant.PLANTS)
    unroll: int = 1  # lax.scan unroll factor (a performance knob, not a semantic one)
    checkpoint_every: int = 0  # >0: rematerialise blocks of this many steps in reverse mode,
    # so a gradient through n steps stores n / checkpoint_every carries instead of n
    hardware: bool = False  # run the sensor, delay and actuator model (docs/model.md §12)
    max_delay: int = 0  # the largest command delay the program holds [periods]
    noisy: tuple = ()  # the measured channels with sensor noise (the others have none)
    quantised: tuple = ()  # the measured channels with a quantum
    motor_dynamics: bool = True  # run the motors' slew limit and lag (False: none is set)
    biased: tuple = ("theta", "theta_dot", "v", "s", "phi", "phi_dot", "X", "Y")  # channels
    # with a sensor bias (the others' are zero; by default all may have one)
    requirements: tuple = ()  # requirements.Requirement: their robustness joins the metrics
    temperature: float = 0.0  # >0: also the smooth robustness (soft minima at this temperature)
    truncate_every: int = 0  # >0: truncated backpropagation, the gradient does not flow through
    # the loop's state across blocks of this many steps (0: the exact gradient; values unchanged)
    fall_slope: bool = False  # with a temperature: a fallen sample's smooth no-fall value falls
    # with the share of the horizon lost (requirements.py); exact values unchanged


def program_record(config: SimConfig) -> dict:
    """``config`` as provenance records it (the requirement fields only where set, so outputs
    without requirements record what they did before these fields existed)."""
    d = config._asdict()
    if not config.truncate_every:
        d.pop("truncate_every")
    if not config.fall_slope:
        d.pop("fall_slope")
    if not config.requirements:
        d.pop("requirements")
        d.pop("temperature")
    else:
        d["requirements"] = [r.text for r in config.requirements]
    return d


def make_config(T: float = 150.0, dt: float = 1e-3, **kw: Any) -> SimConfig:
    """A :class:`SimConfig` for horizon ``T`` [s] at period ``dt`` [s]."""
    return SimConfig(dt=float(dt), n_steps=int(round(T / dt)), **kw)


class Trajectory(NamedTuple):
    """Decimated record, one entry per ``record_every`` steps, the start included. Leaves are
    one sample's series ``(n_records,)`` or a batch's ``(n_samples, n_records)``."""

    t: Series  # [s]
    state: RobotState  # the true state (SI units)
    x_d: Series  # reference point [m]
    y_d: Series
    c_theta: Series  # the torque commanded for the step that ended at t (0 at the start) [N m]
    c_phi: Series
    alive: BoolSeries
    s_d: Series | tuple[()] = ()  # the controllers' references of s [m] and phi [rad] at t
    phi_d: Series | tuple[()] = ()
    measured: RobotState | tuple[()] = ()  # with the hardware model: the measurement the controllers see at t
    tau_l: Series | tuple[()] = ()  # with the hardware model: the motor torques after delay, slew limit and lag,
    tau_r: Series | tuple[()] = ()  # before the per-wheel limit and the disturbance [N m]

    def to_pandas(self) -> pd.DataFrame:
        """The record as a ``pandas.DataFrame``, one row per record (a batch: a ``sample``
        column first), columns named with their SI unit: ``t_s``, the state (``X_m``, ...,
        ``theta_rad``, ...), ``x_d_m, y_d_m, s_d_m, phi_d_rad``, ``c_theta_Nm, c_phi_Nm``,
        ``alive``, and with the hardware model ``measured_*`` and ``tau_l_Nm, tau_r_Nm``."""
        import numpy as np
        import pandas as pd

        cols: dict[str, Any] = {"t_s": self.t}
        cols.update({f"{k}_{CHANNEL_UNITS[k]}": v for k, v in self.state._asdict().items()})
        cols.update(x_d_m=self.x_d, y_d_m=self.y_d, s_d_m=self.s_d, phi_d_rad=self.phi_d,
                    c_theta_Nm=self.c_theta, c_phi_Nm=self.c_phi, alive=self.alive)
        if isinstance(self.measured, RobotState):
            cols.update({f"measured_{k}_{CHANNEL_UNITS[k]}": v
                         for k, v in self.measured._asdict().items()})
        cols.update(tau_l_Nm=self.tau_l, tau_r_Nm=self.tau_r)
        cols = {k: np.asarray(v) for k, v in cols.items() if not (isinstance(v, tuple) and v == ())}
        t = cols["t_s"]
        if t.ndim == 1:
            return pd.DataFrame(cols)
        n, m = t.shape
        out: dict[str, np.ndarray] = {"sample": np.repeat(np.arange(n), m)}
        out.update({k: v.reshape(-1) for k, v in cols.items()})
        return pd.DataFrame(out)


class LoopCarry(NamedTuple):
    k: jax.Array  # step index
    state: RobotState
    cstate: Any  # controller's internal state
    s_d: jax.Array  # [m]
    phi_d: jax.Array  # [rad]
    acc: MetricAcc
    alive: jax.Array  # bool
    fell_at: jax.Array  # [s], NaN until a fall
    c_theta: jax.Array  # last applied inputs [N m]
    c_phi: jax.Array
    motor: Any  # MotorState with the hardware model, else ()
    req: Any = ()  # requirements.ReqAcc with requirements, else ()


class Loop(NamedTuple):
    """What every step of one sample's loop reads (closed over by the scan, not carried)."""

    controller: Controller
    gain_parts: Any  # the gains split into scalars (``_fast.loop.split_leaves``) ...
    join_gains: Callable[[Any], Any]  # ... and rebuilt by this inside the step (the gains)
    params: PlantParams  # the true plant
    model: Coefficients  # the controller's model of the plant
    linear: tuple  # (A, B): the plant in use linearised on that model (Observation.linear)
    scenario: Scenario
    plant_step: Callable[[RobotState, Inputs, PlantParams], RobotState]  # one RK4 period
    dt: float
    k_start: jax.Array  # first step of the disturbance pulse
    k_stop: jax.Array  # first step after it
    dtype: Any
    hardware: bool  # SimConfig.hardware
    max_delay: int
    noisy: tuple  # SimConfig.noisy
    quantised: tuple  # SimConfig.quantised
    motor_dynamics: bool  # SimConfig.motor_dynamics
    biased: tuple  # SimConfig.biased
    requirements: tuple = ()  # SimConfig.requirements
    temperature: float = 0.0
    fall_slope: bool = False  # SimConfig.fall_slope


def _where(cond, a, b):
    return jax.tree_util.tree_map(lambda x, y: jnp.where(cond, x, y), a, b)


def _all_bounded(tree, bound):
    """True when every leaf is finite and within ``bound`` in magnitude (a yaw loop that diverges
    exponentially is as lost as a NaN, and its squares would overflow the metric sums)."""
    ok = jnp.asarray(True)
    for x in jax.tree_util.tree_leaves(tree):
        ok = ok & jnp.all(jnp.abs(x) <= bound)  # False for NaN too
    return ok


def initial_state(scenario: Scenario, dtype) -> RobotState:
    """docs/model.md §3: at rest, upright, heading along the reference, tracked point on it;
    with the initial tilt, heading error and offset of §12.1 (all zero by default)."""
    phi0 = start_heading(scenario.trajectory) + scenario.heading0
    r0 = reference(scenario.trajectory, 0.0)
    a = scenario.kinematic.a
    z = jnp.zeros((), dtype)
    return RobotState(
        X=jnp.asarray((r0.x + scenario.offset_x) - a * jnp.cos(phi0), dtype),
        Y=jnp.asarray((r0.y + scenario.offset_y) - a * jnp.sin(phi0), dtype),
        s=z, v=z, theta=jnp.asarray(z + scenario.theta0, dtype), theta_dot=z,
        phi=jnp.asarray(phi0, dtype),
        phi_dot=z,
    )


def _reference_and_rate(traj, t):
    # the figure-eight by its fast form (the hot path of every paper result), others as written
    return (_fast_reference_and_rate if isinstance(traj, Figure8) else reference_and_rate)(traj, t)


def _observe(scenario, model_k, t, state, s_d, phi_d, linear=(), payload=()):
    r, r_rate = _reference_and_rate(scenario.trajectory, t)
    (v_d, w_d), (v_d_dot, w_d_dot) = kinematic_law_and_rate(
        scenario.kinematic, r, r_rate, state.X, state.Y, state.phi, state.v, state.phi_dot
    )
    obs = Observation(state, s_d, phi_d, v_d, w_d, v_d_dot, w_d_dot, model_k, linear, payload)
    return obs, r


def plant_stepper(plant: str, dt: float):
    """One RK4 period of ``plant`` with the inputs held (the paper plant's written out)."""
    return paper_rk4(dt) if plant == "paper" else rk4(get_plant(plant), dt)


def make_loop(controller: Controller[Gains], config: SimConfig, gains: Gains, params: PlantParams,
              model: PlantParams, scenario: Scenario) -> Loop:
    dtype = jnp.result_type(params.Mp)
    dt = config.dt
    gain_parts, join_gains = split_leaves(gains)
    k_start = jnp.round(scenario.disturbance_start / dt)
    if scenario.disturbance_signal is not None:
        check_window(scenario.disturbance_signal, config.n_steps, dt)
    # the nominal linearisation (Observation.linear), for a controller that reads it: a Jacobian
    # of the dynamics traced for every loop built (four a slot program), which a controller that
    # does not read it left out of the compiled program anyway
    linear = linearise(get_plant(config.plant), model) if controller.reads_linear else ()
    return Loop(controller, gain_parts, join_gains, params, paper_coefficients(model), linear, scenario,
                plant_stepper(config.plant, dt), dt, k_start,
                k_start + jnp.round(scenario.disturbance_duration / dt), dtype, config.hardware,
                config.max_delay, config.noisy, config.quantised, config.motor_dynamics,
                config.biased, config.requirements, config.temperature, config.fall_slope)


def initial_carry(loop: Loop) -> LoopCarry:
    """At rest at ``t = 0``, the controller's state from the first observation."""
    dtype = loop.dtype
    state0 = initial_state(loop.scenario, dtype)
    z = jnp.zeros((), dtype)
    k0 = jnp.zeros((), jnp.int32)
    # the reference's start heading: equal to state0.phi unless there is a heading error
    phi_d0 = jnp.asarray(start_heading(loop.scenario.trajectory), dtype)
    seen = (measure(state0, loop.scenario.hardware, k0, loop.noisy, loop.quantised, loop.biased)
            if loop.hardware else state0)
    obs0, _ = _observe(loop.scenario, loop.model, z, seen, z, phi_d0, loop.linear, loop.params.Mp)
    return LoopCarry(
        k=k0, state=state0,
        cstate=loop.controller.init(loop.join_gains(loop.gain_parts), obs0),
        s_d=z, phi_d=phi_d0, acc=init_acc(dtype), alive=jnp.asarray(True),
        fell_at=jnp.full((), jnp.nan, dtype), c_theta=z, c_phi=z,
        motor=motor_state(loop.max_delay, dtype) if loop.hardware else (),
        req=init_req(loop.requirements, loop.temperature, dtype, loop.fall_slope) if loop.requirements else (),
    )


def step(loop: Loop, c: LoopCarry) -> LoopCarry:
    """One control period (module docstring); a fallen or diverged sample stays frozen."""
    if loop.hardware:
        return _hardware_step(loop, c)
    dtype, dt, scenario = loop.dtype, loop.dt, loop.scenario
    gains = loop.join_gains(loop.gain_parts)
    t = c.k.astype(dtype) * dt
    obs, r = _observe(scenario, loop.model, t, c.state, c.s_d, c.phi_d, loop.linear, loop.params.Mp)
    e = tracking_error(r, c.state.X, c.state.Y, c.state.phi, scenario.kinematic.a)
    ct, cp = loop.controller.output(gains, c.cstate, obs)
    u_d = _disturbance(loop, c.k)
    inputs = Inputs(ct, cp, u_d)
    new_state = loop.plant_step(c.state, inputs, loop.params)
    rates = loop.controller.rates(gains, c.cstate, obs)
    new_cstate = jax.tree_util.tree_map(lambda x, xd: x + dt * xd, c.cstate, rates)
    ok = _all_bounded((new_state, new_cstate, ct, cp), scenario.divergence_bound)
    c_l, c_r = wheel_torques(inputs)
    acc = update_acc(c.acc, c.alive, c.k == 0, e, new_state.theta, ct, c_l, c_r)
    req = _update_req(loop, c, ok, new_state, e, c_l, c_r, ct)
    return _advance_carry(c, ok, new_state, new_cstate, obs, acc, ct, cp, (), dt, dtype, scenario, req)


def _update_req(loop: Loop, c: LoopCarry, ok, new_state, e, c_l, c_r, ct):
    if not loop.requirements:
        return ()
    return update_req(c.req, loop.requirements, loop.temperature, c.alive, ok, c.k, loop.dt,
                      loop.scenario.theta_fall, Signals(new_state.theta, new_state.v, e, c_l, c_r, ct),
                      c.state.theta)


def _pulse(loop: Loop, k):
    """The pulse at period ``k``: its amplitude inside its window, else 0."""
    kf = k.astype(loop.dtype)
    pulse = (kf >= loop.k_start) & (kf < loop.k_stop)
    return jnp.where(pulse, loop.scenario.disturbance, 0.0).astype(loop.dtype)


def _disturbance(loop: Loop, k):
    """The disturbance ``u_d`` at period ``k``: the pulse, plus the signal where there is one
    (without one the program is the pulse's alone, as before signals existed)."""
    u_d = _pulse(loop, k)
    sig = loop.scenario.disturbance_signal
    if sig is None:
        return u_d
    return u_d + signal_at(sig, k, loop.dt, loop.dtype)


def _advance_carry(c, ok, new_state, new_cstate, obs, acc, ct, cp, motor, dt, dtype, scenario, req=()):
    """The next carry: everything moves if the sample is alive and the step stayed bounded."""
    fall = c.alive & ((~ok) | (jnp.abs(new_state.theta) > scenario.theta_fall))
    move = c.alive & ok
    return LoopCarry(
        k=c.k + 1,
        state=_where(move, new_state, c.state),
        cstate=_where(move, new_cstate, c.cstate),
        s_d=jnp.where(move, c.s_d + obs.v_d * dt, c.s_d),
        phi_d=jnp.where(move, c.phi_d + obs.w_d * dt, c.phi_d),
        acc=acc,
        alive=c.alive & ~fall,
        fell_at=jnp.where(fall, (c.k + 1).astype(dtype) * dt, c.fell_at),
        c_theta=jnp.where(move, ct, c.c_theta),
        c_phi=jnp.where(move, cp, c.c_phi),
        motor=_where(move, motor, c.motor),
        req=req,
    )


def _hardware_step(loop: Loop, c: LoopCarry) -> LoopCarry:
    """One period with sensors, delay and actuators (docs/model.md §12.2-12.4): the controllers
    see the measurement, the plant the delayed, limited wheel torques; metrics the truth."""
    dtype, dt, scenario, hw = loop.dtype, loop.dt, loop.scenario, loop.scenario.hardware
    gains = loop.join_gains(loop.gain_parts)
    t = c.k.astype(dtype) * dt
    seen = measure(c.state, hw, c.k, loop.noisy, loop.quantised, loop.biased)
    obs, r = _observe(scenario, loop.model, t, seen, c.s_d, c.phi_d, loop.linear, loop.params.Mp)
    e = tracking_error(r, c.state.X, c.state.Y, c.state.phi, scenario.kinematic.a)
    ct, cp = loop.controller.output(gains, c.cstate, obs)
    u_d = _disturbance(loop, c.k)
    at, ap = delayed(hw, c.motor, ct, cp)
    tau_l, tau_r, c_l, c_r, saturated = actuate(hw, c.motor, at, ap, u_d, dt, loop.motor_dynamics)
    inputs = Inputs(c_l + c_r, c_l - c_r, jnp.zeros((), dtype))
    new_state = loop.plant_step(c.state, inputs, loop.params)
    rates = loop.controller.rates(gains, c.cstate, obs)
    new_cstate = jax.tree_util.tree_map(lambda x, xd: x + dt * xd, c.cstate, rates)
    motor = MotorState(tau_l, tau_r, remember(c.motor, ct, cp))
    ok = _all_bounded((new_state, new_cstate, ct, cp, tau_l, tau_r), scenario.divergence_bound)
    acc = update_acc(c.acc, c.alive, c.k == 0, e, new_state.theta, ct, c_l, c_r, saturated)
    req = _update_req(loop, c, ok, new_state, e, c_l, c_r, ct)
    return _advance_carry(c, ok, new_state, new_cstate, obs, acc, ct, cp, motor, dt, dtype, scenario, req)


def advance(loop: Loop, config: SimConfig, carry: LoopCarry, n: int) -> LoopCarry:
    """``n`` periods: one scan, or with ``config.checkpoint_every`` a scan of rematerialised
    blocks (reverse mode then stores a carry per block instead of per step)."""
    body = lambda c, _: (step(loop, c), None)

    def plain(c, m):
        if m == 0:
            return c
        return jax.lax.scan(body, c, None, length=m, unroll=min(config.unroll, m))[0]

    if config.truncate_every > 0:
        return truncated(plain, config, carry, n)
    ce = config.checkpoint_every
    if ce <= 0 or n <= ce:
        return plain(carry, n)
    block = jax.checkpoint(lambda c, _: (plain(c, ce), None))
    carry, _ = jax.lax.scan(block, carry, None, length=n // ce)
    return plain(carry, n - (n // ce) * ce)


def detach(c: LoopCarry) -> LoopCarry:
    """``c`` with the loop's state (plant, controller, references, inputs, motors) cut from the
    gradient; the step index, the metrics' and the requirements' accumulators keep theirs."""
    cut = jax.lax.stop_gradient
    return c._replace(state=cut(c.state), cstate=cut(c.cstate), s_d=cut(c.s_d), phi_d=cut(c.phi_d),
                      c_theta=cut(c.c_theta), c_phi=cut(c.c_phi), motor=cut(c.motor))


def truncated(plain, config: SimConfig, carry: LoopCarry, n: int) -> LoopCarry:
    """``n`` periods in blocks of ``config.truncate_every``, each started from a :func:`detach`-ed
    carry: the values are the plain scan's, the gradient the sum of each block's own sensitivity
    (truncated backpropagation, not the exact gradient; blocks rematerialised with
    ``checkpoint_every``)."""
    te = config.truncate_every
    block = lambda c, _: (plain(detach(c), te), None)
    if config.checkpoint_every > 0:
        block = jax.checkpoint(block)
    carry, _ = jax.lax.scan(block, carry, None, length=n // te)
    return plain(detach(carry), n - (n // te) * te) if n % te else carry


def snapshot(loop: Loop, c: LoopCarry) -> Trajectory:
    t = c.k.astype(loop.dtype) * loop.dt
    r = reference(loop.scenario.trajectory, t)
    hw = {}
    if loop.hardware:
        hw = dict(measured=measure(c.state, loop.scenario.hardware, c.k, loop.noisy, loop.quantised),
                  tau_l=c.motor.tau_l, tau_r=c.motor.tau_r)
    return Trajectory(t=t, state=c.state, x_d=r.x, y_d=r.y, c_theta=c.c_theta, c_phi=c.c_phi,
                      alive=c.alive, s_d=c.s_d, phi_d=c.phi_d, **hw)


def advance_recording(loop: Loop, config: SimConfig, carry: LoopCarry):
    """The whole horizon with a snapshot every ``config.record_every`` periods, the start
    included: ``(final carry, Trajectory)``."""
    every = config.record_every
    n_blocks = config.n_steps // every

    def block(c, _):
        c = advance(loop, config, c, every)
        return c, snapshot(loop, c)

    first = snapshot(loop, carry)
    carry, recs = jax.lax.scan(block, carry, None, length=n_blocks)
    traj = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[None], b]), first, recs)
    return advance(loop, config, carry, config.n_steps - n_blocks * every), traj


def rollout(controller: Controller[Gains], config: SimConfig, gains: Gains, params: PlantParams,
            model: PlantParams, scenario: Scenario) -> tuple[Metrics, Trajectory | None]:
    """One sample: returns ``(Metrics, Trajectory | None)``. Un-jitted; see :func:`simulate`.

    ``gains``, ``params`` and ``scenario`` have scalar leaves (``(2, 6)`` for an LQR ``K``);
    ``model`` is the plant the controller was designed on (its internal model)."""
    loop = make_loop(controller, config, gains, params, model, scenario)
    carry = initial_carry(loop)
    traj = None
    if config.record_every > 0:
        carry, traj = advance_recording(loop, config, carry)
    else:
        carry = advance(loop, config, carry, config.n_steps)
    return carry_metrics(loop, carry), traj


def carry_metrics(loop: Loop, c: LoopCarry) -> Metrics:
    """The metrics of a finished (or fallen) carry, with the requirements' robustness."""
    m = finalize(c.acc, ~c.alive, c.fell_at, loop.dt)
    if not loop.requirements:
        return m
    horizon = c.k.astype(loop.dtype) * loop.dt
    return m._replace(robustness=finalize_req(c.req, loop.requirements, loop.temperature, m, horizon))


@functools.partial(jax.jit, static_argnames=("controller", "config"))
def simulate_batch(controller: Controller[Gains], config: SimConfig, gains: Gains,
                   params: PlantParams[Batch], model: PlantParams,
                   scenario: Scenario[Batch]) -> tuple[Metrics, Trajectory | None]:
    """The compiled program: ``gains``, ``params``, ``scenario`` carry a leading sample axis on
    every leaf but a shared path's (:func:`~twsbr_jax.sim.batching.is_shared`), ``model`` is
    shared. Returns ``(Metrics, Trajectory | None)`` with that axis.

    ``scenario.hardware`` is read only when ``config.hardware`` is on (delays only up to
    ``config.max_delay``, noise, quanta and biases only on ``config.noisy``, ``config.quantised``
    and ``config.biased``, slew limits and lags only with ``config.motor_dynamics``):
    set them with ``hardware.program_settings(scenario.hardware)``, as :func:`simulate` and the
    sweeps do."""
    f = functools.partial(rollout, controller, config)
    return jax.vmap(f, in_axes=(0, 0, None, sample_axes(scenario)))(gains, params, model, scenario)


def simulate(controller: Controller[Gains], gains: Gains | None = None,
             params: PlantParams[ArrayLeaf] | None = None, *, scenario: Scenario[ArrayLeaf] | None = None,
             model: PlantParams[ArrayLeaf] | None = None,
             T: float = 150.0, dt: float = 1e-3, record_every: int = 0, plant: str = "paper",
             dtype: DTypeLike = jnp.float64) -> tuple[Metrics, Trajectory | None]:
    """One sample, the single-robot entry point: returns ``(Metrics, Trajectory | None)`` with
    scalar leaves. ``gains`` default to the controller's (Table 2), ``params`` and ``model`` to
    Table 1. float64 needs JAX's 64-bit mode (``jax.config.update("jax_enable_x64", True)``)."""
    dtype = validate.dtype(dtype)
    T, dt = validate.horizon(T, dt)
    plant = check_plant(plant)
    gains = controller.default_gains() if gains is None else gains
    params = PlantParams() if params is None else params
    model = PlantParams() if model is None else model
    scenario = Scenario() if scenario is None else scenario
    sig = scenario.disturbance_signal
    if sig is not None and jnp.ndim(sig.values) != 1:
        raise ValueError(f"disturbance signal: one sample's control points are (K,), got shape "
                         f"{jnp.shape(sig.values)}")
    record_every = validate.integer("record_every", record_every, minimum=0)
    config = make_config(T, dt, record_every=record_every, plant=plant,
                         **program_settings(scenario.hardware))
    one = lambda tree: broadcast_tree(tree, 1, dtype)
    m, tr = simulate_batch(controller, config, one(gains), one(params), cast_tree(model, dtype),
                           one(scenario))
    return jax.tree_util.tree_map(lambda x: x[0], (m, tr))
