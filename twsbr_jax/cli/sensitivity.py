"""``twsbr sensitivity``: Sobol' first-order and total indices, with bootstrap 95 % intervals, of
a metric, the fall indicator or the requirements' robustness over a sweep's random axes, and
derivative-based indices from exact gradients (``twsbr_jax.analysis.sensitivity``,
docs/sensitivity.md)."""

from __future__ import annotations

import dataclasses
import json
import sys

from twsbr_jax.analysis.sensitivity import (
    NOISE_MODES,
    OUTPUTS,
    Sobol,
    check_output,
    save,
    sensitivity,
    sensitivity_inputs,
)
from twsbr_jax.cli import plans
from twsbr_jax.cli.common import progress as _progress
from twsbr_jax.cli.sweep import add_sweep_args
from twsbr_jax.core import validate
from twsbr_jax.sim.requirements import parse_requirements
from twsbr_jax.study.plan import SweepPlan

#: The sweep's own flags, read here as the analysis reads them.
_HELPS = {
    "samples": "N base samples, a power of two >= 8: N (D + 2) points for D random axes (default 1024)",
    "chunk": "simulations per compiled batch (default 1024)",
    "seed": "seed of the sensor-noise realisations (default 0)",
}


def register(commands) -> None:
    p = commands.add("sensitivity", help="Sobol' indices (and DGSM) of a metric, the fall indicator "
                                         "or a requirement over a sweep's random axes", helps=_HELPS)
    add_sweep_args(p)
    p.defaults(samples="1024")
    p.job(build, run_sensitivity)
    g = p.group("sensitivity (docs/sensitivity.md)")
    g.add("--metric", default=None,
          help="the output: a metric column, fell (the fall indicator) or robustness (of the "
               "--require requirements); default robustness with --require, else "
               f"rms_tracking_error_m. Choices: {', '.join(OUTPUTS)}")
    g.add("--realisations", default="1",
          help="sensor noise: average each point over R noise realisations (sample indices "
               "0..R-1, the same for every point; default 1)")
    g.add("--noise", default="averaged",
          help=f"sensor noise as {' or '.join(NOISE_MODES)}: averaged over --realisations, or "
               "one grouped input noise_key drawn per point (default averaged)")
    g.add("--resamples", default="1000", help="bootstrap resamples of the intervals (default 1000)")
    g.add("--sobol-seed", default="0",
          help="seed of the Sobol' sequence's scrambling and of the bootstrap (default 0)")
    g.add("--dgsm", action="store_true",
          help="also the derivative-based indices (DGSM) from exact gradients of the smooth "
               "robustness, and their bound on the total indices")
    g.add("--temperature", default="0.01",
          help="of the smooth robustness the DGSM's gradients follow (default 0.01)")
    g.add("--hsic", action="store_true",
          help="also HSIC dependence indices (R2HSIC, permutation p-values) on the A and B points; "
               "of robustness: the target version, the indicator of a violated requirement")
    g.add("--hsic-points", default="1024", help="points of the HSIC estimate (default 1024)")
    g.add("--permutations", default="200", help="permutations of the HSIC p-values (default 200)")
    g.add("--json", action="store_true",
          help='print the result as JSON: {"S1", "ST", "S1_conf", "ST_conf", ...}, each keyed '
               "by the axis's column")
    g.add("--out", default=None, metavar="DIR",
          help="write sensitivity.json, sensitivity.csv, points.csv and sensitivity.png here")


@dataclasses.dataclass(frozen=True)
class SensitivityJob:
    """A ``twsbr sensitivity``: the plan, its output, requirements and Sobol' options, and what
    is written and printed."""

    plan: SweepPlan
    output: str
    requirements: tuple[str, ...]
    options: Sobol
    out: str | None = None
    json: bool = False


def build(v) -> SensitivityJob:
    """The plan, output, requirements and options from the job's values (the flags' or a study
    job's), every value checked before anything is compiled."""
    if v.text("scheduler") is not None or v.text("scheduler-file") is not None:
        raise v.fail("scheduler" if v.given("scheduler") else "scheduler-file",
                     "twsbr sensitivity runs in this process: --scheduler is not supported")
    plan = plans.sweep_plan(v)
    reqs = list(v.items("require"))
    output = v.text("metric") or ("robustness" if reqs else "rms_tracking_error_m")
    v.check("metric" if v.given("metric") else None, check_output, output)
    if reqs and output != "robustness":
        raise v.fail(None, f"--require gives a robustness output, but --metric is {output!r}: "
                           "drop one of them (or --metric robustness)")
    reqs = reqs or (["no-fall"] if output == "robustness" else [])
    if reqs:
        parse_requirements(reqs, plan.sim.T)
    options = v.check(None, lambda: Sobol(
        samples=v.text("samples"), resamples=v.text("resamples"), seed=v.text("sobol-seed"),
        batch=v.text("chunk"), realisations=v.text("realisations"), noise=v.text("noise"),
        dgsm=v.flag("dgsm"), temperature=v.text("temperature"), hsic=v.flag("hsic"),
        hsic_points=v.text("hsic-points"), permutations=v.text("permutations")))
    if options.dgsm and output != "robustness":
        raise v.fail("dgsm", "--dgsm follows the gradient of a requirement's robustness: give --require REQ")
    v.check(None, sensitivity_inputs, plan)
    out = v.one("out", lambda t: (validate.writable_file(t, create=False), t)[1])
    return SensitivityJob(plan, output, tuple(reqs), options, out, v.flag("json"))


def run_sensitivity(job: SensitivityJob, *, invocation=None, check_only: bool = False) -> None:
    plan, output, reqs, options = job.plan, job.output, list(job.requirements), job.options
    if job.out is not None:
        validate.writable_dir(job.out, create=not check_only)
    if check_only:
        return
    r = sensitivity(plan, output, options, progress=_progress())
    rec = r.to_json()
    rec["requirements"] = reqs
    if job.out is not None:
        title = f"{plan.controller.name}: {output}" + (f" of {' and '.join(reqs)}" if reqs else "")
        rec["files"] = save(r, job.out, title=title,
                            extra={"requirements": reqs, "invocation": invocation})
    if job.json:
        print(json.dumps(rec, allow_nan=False))
    else:
        print(f"Sobol' indices of {output}" + (f" ({' and '.join(reqs)})" if reqs else "")
              + f": N = {r.samples} base samples, {r.evaluations} points, {r.simulations} simulations "
              f"({r.wall_s:.1f} s)")
        w = max(len(c) for c in r.inputs)
        print(f"  {'input':<{w}}  {'S1':>16}  {'ST':>16}" + ("  DGSM bound on ST" if r.dgsm else ""))
        for c in r.inputs:
            line = (f"  {c:<{w}}  {r.S1[c]:7.3f} +- {r.S1_conf[c]:5.3f}  "
                    f"{r.ST[c]:7.3f} +- {r.ST_conf[c]:5.3f}")
            if r.dgsm and c in r.dgsm["bound"]:
                b = r.dgsm["bound"][c]
                line += f"  {b:.3g}" if b is not None else "  -"
            print(line)
        if r.hsic is not None and "R2HSIC" in r.hsic:
            print(f"HSIC of {r.hsic['target']} on {r.hsic['points']} points: "
                  + ", ".join(f"{c} R2 {r.hsic['R2HSIC'][c]:.3g} (p {r.hsic['p_value'][c]:.3g})" for c in r.inputs))
        elif r.hsic is not None:
            print(f"HSIC of {r.hsic['target']}: {r.hsic['error']}")
        print(f"output mean {r.mean:.6g}, variance {r.variance:.6g}; fell in "
              f"{100 * (r.fell_share or 0.0):.2f} % of the simulations")
    if job.out is not None:
        print(f"twsbr sensitivity: wrote {', '.join(rec['files'])}", file=sys.stderr)
