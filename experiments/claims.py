"""The paper's claims (docs/model.md §7), one by one, against ``results/paper_cases.csv``.

Prints the Markdown table that the README's "Reproduction" section carries. Every number is
read from the CSV; the verdicts follow the stated rules, so a changed result changes the table.

Run: ``python experiments/claims.py [results/paper_cases.csv]``.
"""

from __future__ import annotations

import sys

import pandas as pd


def main(path="results/paper_cases.csv"):
    df = pd.read_csv(path)
    r = lambda ctrl, gains, case: df[(df.controller == ctrl) & (df.gains == gains) & (df.case == case)].iloc[0]

    def track(x):
        return "fell at %.2f s" % x.fell_at_s if x.fell else "rms %.3f m, max|θ| %.2f°" % (
            x.rms_tracking_error_m, x.max_abs_theta_deg)

    rows = []
    c1 = {k: r(*k, 1) for k in (("lqr", "paper"), ("smc", "paper"), ("pid", "paper"), ("pid", "search"))}
    all_track = all(not x.fell and x.rms_tracking_error_m < 0.1 for x in c1.values())
    rows.append(("1: all three track (rms < 0.1 m, no fall)",
                 "; ".join(f"{k[0]}/{k[1]}: {track(x)}" for k, x in c1.items()),
                 "yes" if all_track else "no"))
    pid_slow = c1[("pid", "search")].rms_tracking_error_m > c1[("lqr", "paper")].rms_tracking_error_m
    rows.append(("1: PID oscillatory and slower than LQR/SMC",
                 f"Table 2 PID falls; search-set PID rms {c1[('pid', 'search')].rms_tracking_error_m:.3f} m "
                 f"vs LQR {c1[('lqr', 'paper')].rms_tracking_error_m:.3f} m, max|θ| "
                 f"{c1[('pid', 'search')].max_abs_theta_deg:.2f}° vs {c1[('lqr', 'paper')].max_abs_theta_deg:.2f}°",
                 "yes" if pid_slow else "no"))
    s1, l1 = c1[("smc", "paper")], c1[("lqr", "paper")]
    rows.append(("1: SMC balances the body best (smallest peak tilt)",
                 f"max|θ| smc {s1.max_abs_theta_deg:.2f}° vs lqr {l1.max_abs_theta_deg:.2f}°",
                 "yes" if s1.max_abs_theta_deg < l1.max_abs_theta_deg else "no"))
    rows.append(("1: SMC torques much more aggressive at the start, no chattering with tanh",
                 f"peak wheel torque smc {s1.peak_torque_Nm:.1f} N m vs lqr {l1.peak_torque_Nm:.1f} N m; "
                 f"chattering index smc {s1.chattering_Nm_per_s:.2f} vs lqr {l1.chattering_Nm_per_s:.2f} N m/s",
                 "yes" if s1.peak_torque_Nm > 3 * l1.peak_torque_Nm else "no"))
    for ctrl, gains, claim in (("pid", "search", 1.5), ("lqr", "paper", 0.25)):
        x = r(ctrl, gains, 2)
        rows.append((f"2: pulse raises the body angle by about {claim}° ({ctrl})",
                     f"{ctrl}/{gains}: tilt added by the pulse {x.dtheta_vs_case1_deg:.3f}° "
                     f"(max|θ| {x.max_abs_theta_deg:.2f}°, set by the start)",
                     "yes" if 0.5 * claim <= x.dtheta_vs_case1_deg <= 2 * claim else "no"))
    s2, l2 = r("smc", "paper", 2), r("lqr", "paper", 2)
    rows.append(("2: SMC almost unaffected by the pulse (less than LQR)",
                 f"smc: {s2.dtheta_vs_case1_deg:.3f}° vs lqr {l2.dtheta_vs_case1_deg:.3f}°",
                 "yes" if s2.dtheta_vs_case1_deg < l2.dtheta_vs_case1_deg else "no"))
    p3, p4 = r("pid", "paper", 3), r("pid", "paper", 4)
    q3, q4 = r("pid", "search", 3), r("pid", "search", 4)
    rows.append(("3: PID nearly loses stability at 6 kg",
                 f"Table 2 PID: {track(p3)}; search set: {track(q3)}",
                 "no (Table 2 PID already falls at 3 kg)" if p3.fell else "see numbers"))
    rows.append(("4: PID unstable at 10 kg", f"Table 2 PID: {track(p4)}; search set: {track(q4)}",
                 "yes for Table 2 (but it falls in every case); no for the search set"
                 if p4.fell and not q4.fell else ("yes" if p4.fell else "no")))
    l5 = r("lqr", "paper", 5)
    rows.append(("5: LQR oscillates and loses stability at 50 kg", f"lqr: {track(l5)}",
                 "yes" if l5.fell else "no (stable; falls only above ~69.5 kg, see robustness)"))
    smc = [r("smc", "paper", c) for c in range(1, 6)]
    rows.append(("1-5: SMC stable in all five",
                 "; ".join(f"case {c}: {'fell' if x.fell else 'ok'}" for c, x in enumerate(smc, 1)),
                 "yes" if not any(x.fell for x in smc) else "no"))
    worst = max(x.rms_tracking_error_m for x in smc)
    rows.append(("1-5: SMC tracks as well as LQR",
                 f"SMC rms {min(x.rms_tracking_error_m for x in smc):.3f}-{worst:.3f} m vs LQR "
                 f"{min(r('lqr', 'paper', c).rms_tracking_error_m for c in range(1, 6)):.3f}-"
                 f"{max(r('lqr', 'paper', c).rms_tracking_error_m for c in range(1, 6)):.3f} m",
                 "yes" if worst < 2 * max(r("lqr", "paper", c).rms_tracking_error_m for c in range(1, 6))
                 else "no"))
    cols = ["case", "controller", "gains", "Mp_kg", "disturbance_Nm", "fell", "fell_at_s",
            "rms_tracking_error_m", "max_abs_theta_deg", "dtheta_vs_case1_deg", "peak_torque_Nm",
            "chattering_Nm_per_s"]
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for _, x in df.sort_values(["case", "controller", "gains"]).iterrows():
        cells = [f"{x[c]:.4g}" if isinstance(x[c], float) else str(x[c]) for c in cols]
        print("| " + " | ".join(cells) + " |")
    print()
    print("| paper's claim | this model (`results/paper_cases.csv`) | reproduced? |")
    print("|---|---|---|")
    for a, b, c in rows:
        print(f"| {a} | {b} | {c} |")


if __name__ == "__main__":
    main(*sys.argv[1:])
