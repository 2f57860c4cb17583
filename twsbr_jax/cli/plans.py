"""A job's values (a command line's or a study job's, :class:`~twsbr_jax.cli.options.Values`)
made into the library's objects of a sweep: its :class:`~twsbr_jax.Space`,
:class:`~twsbr_jax.SimOptions`, :class:`~twsbr_jax.SweepPlan` and
:class:`~twsbr_jax.Execution`.

Each key is converted on its own by the converters of ``twsbr_jax.study.text``, so that a
study file's error is its key's; a check of several keys together is the job's. A value drawn
out of its axis's range is that axis's key's: the draws are made again, column by column
(:func:`_located`).
"""

from __future__ import annotations

from typing import Any

from twsbr_jax.cli.options import Values
from twsbr_jax.control import resolve_controller
from twsbr_jax.core import validate
from twsbr_jax.model.params import PlantParams
from twsbr_jax.runtime.cluster import parse_scheduler
from twsbr_jax.sim.requirements import parse_requirements
from twsbr_jax.sim.sharding import local_devices
from twsbr_jax.study import sweep as _sweep
from twsbr_jax.study import uncertainty
from twsbr_jax.study.axes import check_positive
from twsbr_jax.study.plan import Execution, GainSet, SimOptions, Space, SweepPlan
from twsbr_jax.study.sweep import gain_set, plan_sweep
from twsbr_jax.study.text import CONVERTERS, GROUPS, assemble_space, gain_axis, metric_names, model_value, signal_axis

_SCALARS = ("torque_limit", "slew_limit", "motor_tau", "delay_steps", "theta0", "heading0",
            "offset_x", "offset_y")


class Axes:
    """The axes of a job's keys, each converted on its own; ``columns``: the result column of a
    random axis -> ``(key, entry, spec or None)``, where its draws are checked."""

    def __init__(self, v: Values, path):
        self.v, self.path = v, path
        self.columns: dict[str, tuple] = {}

    def axis(self, key, fn, entry=None, column=None):
        """``fn`` of a key's text (of its entry's) -> ``(spec, axis)``, the axis's column noted."""
        v = self.v
        out = v.one(key, fn) if entry is None else v.convert(key, fn, v.entries(key)[entry], entry)
        if out is None:
            return None
        spec, ax = out
        self.columns[spec.column if spec is not None else column] = (key, entry, spec)
        return ax

    def spec(self, keyword, name=None):
        def fn(t):
            (spec, ax), = uncertainty.parse_axes({keyword: t if name is None else {name: t}},
                                                 reference=self.path)
            return spec, ax
        return fn

    def table(self, key, keyword):
        return {f: self.axis(key, self.spec(keyword, f), entry=f) for f in self.v.entries(key)}


def _plain(conv):
    return lambda t: (None, conv(t))


def _mass(v: Values, a: Axes, mp_default: str):
    if "Mp" in v.entries("param") and v.given("mp"):
        raise v.fail("param", "give the body mass once: --mp or --param Mp=..., not both",
                     entry="Mp")
    if "Mp" in v.entries("param"):
        mp = a.axis("param", _plain(CONVERTERS["mp"]), entry="Mp", column="Mp_kg")
    else:
        mp = a.axis("mp", _plain(CONVERTERS["mp"]), column="Mp_kg")
    return CONVERTERS["mp"](mp_default) if mp is None else mp


def space(v: Values, ctrl, a: Axes, mp_default: str = "3") -> Space:
    """The job's :class:`Space` (``ctrl``: the controller whose gain names ``gain`` takes)."""
    numbers = {k: v.one(k.replace("_", "-"), CONVERTERS[k])
               for k in ("disturbance_start", "disturbance_duration")}
    kw: dict[str, Any] = dict(
        mp=_mass(v, a, mp_default),
        disturbance=a.axis("disturbance", _plain(CONVERTERS["disturbance"]), column="disturbance_Nm"),
        gain_axes={n: a.axis("gain", _plain(lambda t, n=n: gain_axis(ctrl, n, t)), entry=n, column=n)
                   for n in v.entries("gain")},
        params={f: a.axis("param", a.spec("params", f), entry=f)
                for f in v.entries("param") if f != "Mp"},
        reference=a.path, reference_params=a.table("reference-param", "reference_params"),
        **{group: a.table(group.replace("_", "-"), group) for group, _ in GROUPS},
        **{k: a.axis(k.replace("_", "-"), a.spec(k)) for k in _SCALARS},
        **{k: x for k, x in numbers.items() if x is not None})
    signals = v.table("signal", signal_axis)
    if signals:
        kw["signal"] = signals["u_d"]
    if kw["disturbance"] is None:
        kw["disturbance"] = CONVERTERS["disturbance"]("0")
    return v.check(None, lambda: assemble_space(**kw))


def sim_options(v: Values) -> SimOptions:
    T, dt = v.one("T", CONVERTERS["T"]), v.one("dt", CONVERTERS["dt"])
    try:
        validate.horizon(T, dt)
    except ValueError as e:  # T and dt together: at T where given, else at dt
        raise v.fail("T" if v.given("T") else "dt" if v.given("dt") else None, str(e)) from None
    return SimOptions(T=T, dt=dt, dtype=v.one("dtype", CONVERTERS["dtype"]),
                      plant=v.one("plant", CONVERTERS["plant"]))


def requirements(v: Values, T: float) -> tuple[str, ...]:
    """A job's ``require`` texts, each checked on its own."""
    texts = v.items("require")
    for t in texts:
        v.convert("require", lambda x: parse_requirements([x], T), t)
    return tuple(texts)


def sweep_plan(v: Values) -> SweepPlan:
    """The job's checked :class:`SweepPlan` (a sweep's ``columns`` and ``no-linear`` where the
    subcommand has them)."""
    ctrl = v.one("controller", resolve_controller)
    a = Axes(v, v.one("reference", CONVERTERS["reference"]))
    sp = space(v, ctrl, a)
    gains = v.one("gains", lambda t: gain_set(ctrl, t))
    model = PlantParams()._replace(**v.table("model", model_value))
    samples, seed = v.one("samples", CONVERTERS["samples"]), v.one("seed", CONVERTERS["seed"])
    sim = sim_options(v)
    output: dict[str, Any] = dict(requirements=requirements(v, sim.T))
    if "columns" in v.options:  # a sweep's (a map draws every metric and the stability boundaries)
        output.update(metrics=v.one("columns", lambda t: _sweep.kept_metrics(metric_names("--columns", t))),
                      linear=not v.flag("no-linear"))
    try:
        return plan_sweep(ctrl, sp, gains=gains, model=model, samples=samples, seed=seed, sim=sim,
                          **output)
    except ValueError as e:
        if v.cli:
            raise
        raise _located(v, SweepPlan(controller=ctrl, space=sp, gains=gains or GainSet("paper"),
                                    model=model, samples=samples, seed=seed, sim=sim),
                       a.columns, e) from None


def _located(v: Values, plan: SweepPlan, columns: dict, error: ValueError) -> Exception:
    """The error of a plan: a drawn value out of its axis's range is that axis's key's, the draws
    made again column by column; any other is the job's."""
    try:
        p = _sweep.parse_plan(plan)
        table = _sweep.sample_table(p.columns, plan.samples, plan.seed,
                                    replicate=uncertainty.needs_noise_replicates(p.axes))
    except ValueError:
        return v.fail(None, str(error))
    for column, (key, entry, spec) in columns.items():
        ax = p.columns.get(column)
        if ax is None or not ax.random:
            continue
        drawn = table[column].to_numpy()
        try:
            if spec is not None:
                uncertainty.check_lower(spec, drawn, ax.text())
            elif column == "Mp_kg":
                check_positive("mp", drawn, ax.text())
        except ValueError as e:
            return v.fail(key, str(e), entry)
    return v.fail(None, str(error))


def scheduler(v: Values) -> tuple[str | None, str | None]:
    """``(scheduler, scheduler_file)``, checked (at most one)."""
    if v.text("scheduler") is not None and v.text("scheduler-file") is not None:
        raise v.fail("scheduler-file", "give --scheduler or --scheduler-file, not both")
    return (v.one("scheduler", lambda t: parse_scheduler(t, None) and t),
            v.one("scheduler-file", lambda t: parse_scheduler(None, t) and t))


def execution(v: Values, local: bool) -> Execution:
    """The job's :class:`Execution`; ``local``: the sweep runs here, on this machine's devices."""
    chunk = v.one("chunk", lambda t: validate.count("chunk", t))
    devices = v.one("devices", lambda t: validate.count("devices", t))
    if local:
        v.one("devices", lambda t: local_devices(validate.count("devices", t)))
    ex = v.check(None, lambda: Execution(chunk=chunk, devices=devices))
    if local and devices is None:
        v.check(None, lambda: local_devices(ex.devices))
    return ex
