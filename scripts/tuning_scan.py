"""The measurements behind docs/tuning.md: the delay scan and the weight scan.

    python scripts/tuning_scan.py                 (everything below)
    python scripts/tuning_scan.py --actuators     (only the actuators' step-response fits)

`--actuators` identifies the car's low level from open-loop steps on the `sav` plant, as one
would on the real car: the drive's response to an acceleration step (0.134 s delay and a
first-order lag, whose time constant is fitted) and the course's effective delay after a
steering step (docs/tuning.md, section 7).

It first prints what `paper` and `gipsa-track` ask of the identified car. The scans run `lpv`
and `nmpc` in lockstep on the `sav` plant, with the soft error box, the
exact (ZOH) discretisation and the compensator of mpc.compensation.compensator.
- The curvature scan compares the LPV MPC scheduled with kappa(s_j) against its mean over
  each period, on `ideal` (no compensator) and `sav` (the NMPC does not use kappa: its column
  repeats).
- The delay scan varies the compensator's base delay, with and without the tyre-lag term, on
  `paper` and `gipsa-track`, with the tuned weights.
- The weight scan varies q and r on `paper` and `gipsa-track`, with the compensator's defaults
  for `sav` (the rest of the parameters are the tuned ones: ZOH, soft box, Table 1's limits).

Each line prints the status, the RMS and max of e_y, the max of e_psi and the RMS of the
steering-rate command, as Markdown table rows (LPV MPC / NMPC in each cell).
"""

from __future__ import annotations

import numpy as np

from mpc.params import TABLE1, TUNED
from mpc.reference.feasibility import demand
from testbed.controllers import COMPENSATION
from testbed.references.scenarios import scenario
from testbed.regression import run_lockstep
from testbed.runner import summarize

# (base delay s, tyre lag): the chosen one with 0.03 s steps either side of it, and the horizon
# without the tyre term at about its mean value over `paper` (0.28 + 0.1 s).
DELAYS = ((0.22, True), (0.25, True), (0.28, True), (0.31, True), (0.34, True),
          (0.25, False), (0.38, False))
# Table 1; the previous tuning (for the kinematic delay predictor); Table 1's q with R_w raised;
# one factor at a time around the chosen weights.
WEIGHTS = [(TABLE1.q, TABLE1.r), ((0.2, 20, 0.1, 1), (50, 50)), ((10, 10, 0.1, 1), (50, 50)),
           ((1, 10, 1, 1), (50, 50)), ((10, 10, 1, 1), (50, 20)), ((10, 10, 1, 1), (50, 200)),
           (TUNED.q, TUNED.r)]


def run(name: str, params, delay: float | None, tyre_lag: bool = True,
        plant: str = "sav") -> dict:
    """One lockstep run of lpv and nmpc; on ``ideal`` (``delay=None``) there is no compensator."""
    comp = None if delay is None else {"delay_s": delay, "tyre_lag": tyre_lag}
    runs = run_lockstep(name, ("lpv", "nmpc"), params, plant=plant, compensation=comp)
    out = {}
    for n, r in runs.items():
        s = summarize(r)
        w = np.array([row.w_delta_radps for row in r.rows] or [np.nan])
        ey, ep = s["lateral_error_m"], s["heading_error_rad"]
        nan = float("nan")  # a controller that never ran (its error is in its status)
        out[n] = (s["status"], 100 * (ey["rms"] or nan), 100 * (ey["max"] or nan),
                  ep["max"] or nan, float(np.sqrt(np.mean(w**2))))
    return out


def cell(out: dict, i: int, fmt: str) -> str:
    return " / ".join(format(out[n][i], fmt) for n in ("lpv", "nmpc"))


def demands() -> None:
    """What `paper` and `gipsa-track` ask of the identified car (docs/tuning.md quotes it)."""
    print("| scenario | max identified δ (rad) | max identified δ rate (rad/s) | "
          "max change of κ in one period (1/m) | max rear slip (rad) |\n|---|---|---|---|---|")
    for name in ("paper", "gipsa-track"):
        t = scenario(name).trajectory()
        d = demand(t)
        rate = d.v_mps * np.gradient(d.delta_identified_rad, t.ds_m)
        k_next = t.curvature(np.minimum(d.s_m + TUNED.ts * d.v_mps, t.length_m))
        print(f"| {name} | {np.abs(d.delta_identified_rad).max():.2f} | "
              f"{np.abs(rate).max():.2f} | {np.abs(k_next - t.kappa).max():.2f} | "
              f"{np.abs(d.rear_slip_rad).max():.3f} |", flush=True)
    print()


def actuators() -> None:
    """The drive's lag and the course's effective delay, fitted to open-loop steps on `sav`."""
    import math

    from mpc.vehicle import SAV, SAV_ACTUATORS
    from testbed.plant import Plant

    print("| speed (m/s) | drive lag after 0.134 s (s) | fit RMS (mm/s) | course delay (s) | "
          "D(v) = 0.28 s + tyre lag (s) |\n|---|---|---|---|---|")
    for v0 in (0.5, 0.7, 1.0, 1.5, 2.0):
        p = Plant("sav")
        p.reset(0, 0, 0, v0, 0)
        t, v = [], []
        for k in range(40):  # a = 0.5 m/s^2 over 0.5 s
            p.apply(0.5 if 5 <= k < 10 else 0.0, 0.0)
            for j in range(p.substeps):
                p._substep()
                if j % 25 == 0:
                    t.append(p.data.time)
                    v.append(p.state().v_mps)
        t, v = np.array(t), np.array(v)
        tt = np.arange(0.0, 4.0, 1e-3)
        u = v0 + 0.5 * np.clip(tt - 0.5 - SAV_ACTUATORS.drive_delay_s, 0.0, 0.5)
        best = (math.inf, 0.0)
        for tau in np.arange(0.05, 0.40, 0.01):
            y = np.empty_like(tt)
            y[0] = v0
            for i in range(1, len(tt)):
                y[i] = y[i - 1] + 1e-3 * (u[i - 1] - y[i - 1]) / tau
            e = float(np.sqrt(np.mean((np.interp(t, tt, y) - v) ** 2)))
            best = min(best, (e, float(tau)))
        p = Plant("sav")
        p.reset(0, 0, 0, v0, 0)
        t, c, sp = [], [], []
        for k in range(25):  # a steering-rate pulse of 0.5 rad/s over 0.2 s
            p.apply(0.0, 0.5 if 2 <= k < 4 else 0.0)
            for j in range(p.substeps):
                p._substep()
                if j % 5 == 0:
                    st = p.state()
                    vry = st.v_y_mps - SAV.l_r_m * st.yaw_rate_radps
                    t.append(p.data.time)
                    c.append(st.psi_rad + math.atan2(vry, st.v_x_cog_mps))
                    sp.append(p.servo.setpoint)
        t, c, sp = np.array(t), np.array(c), np.array(sp)
        gain = SAV.wheelbase_m + SAV.understeer_gradient_at(v0) * v0 * v0
        fit = (math.inf, 0.0)
        for d in np.arange(0.15, 0.6, 0.005):
            rate = v0 * np.tan(np.interp(t - d, t, sp, left=0.0)) / gain
            cm = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(t))])
            fit = min(fit, (float(np.sqrt(np.mean((cm - c) ** 2))), float(d)))
        lag = SAV.mass_kg * v0 / sum(SAV.stiffness_at(v0))
        print(f"| {v0} | {best[1]:.2f} | {1e3 * best[0]:.1f} | {fit[1]:.3f} | {0.28 + lag:.3f} |",
              flush=True)
    print()


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--actuators", action="store_true",
                    help="only the actuators' step-response fits (a few seconds)")
    args = ap.parse_args(argv)
    actuators()
    if args.actuators:
        return 0
    demands()
    base = COMPENSATION["sav"]
    print("| scenario | plant | curvature | e_y RMS (cm) | e_y max (cm) | e_psi max (rad) |\n"
          "|---|---|---|---|---|---|")
    for name in ("paper", "gipsa-track"):
        for plant in ("ideal", "sav"):
            for curv in ("point", "mean"):
                o = run(name, TUNED.with_(curvature=curv),
                        base["delay_s"] if plant == "sav" else None, plant=plant)
                print(f"| {name} | {plant} | {curv} | {cell(o, 1, '.2f')} | {cell(o, 2, '.2f')} "
                      f"| {cell(o, 3, '.3f')} |", flush=True)
    print("\n| scenario | base delay (s) | tyre lag | status | e_y RMS (cm) | e_y max (cm) | "
          "e_psi max (rad) |\n|---|---|---|---|---|---|---|")
    for name in ("paper", "gipsa-track"):
        for d, lag in DELAYS:
            o = run(name, TUNED, d, lag)
            print(f"| {name} | {d} | {'yes' if lag else 'no'} | {cell(o, 0, 's')} | "
                  f"{cell(o, 1, '.2f')} | {cell(o, 2, '.2f')} | {cell(o, 3, '.3f')} |", flush=True)
    print("\n| scenario | q (e_y, e_ψ, v, δ) | r (a, w) | e_y RMS (cm) | e_y max (cm) | "
          "e_ψ max (rad) | \\|w\\| RMS (rad/s) |\n|---|---|---|---|---|---|---|")
    for name in ("paper", "gipsa-track"):
        for q, r in WEIGHTS:
            p = TUNED.with_(q=tuple(map(float, q)), r=tuple(map(float, r)))
            # A weight set the LMIs refuse leaves `lpv` failed, with the reason, in its cell.
            o = run(name, p, base["delay_s"], base["tyre_lag"])
            qs, rs = ", ".join(f"{x:g}" for x in q), ", ".join(f"{x:g}" for x in r)
            print(f"| {name} | {qs} | {rs} | {cell(o, 1, '.2f')} | {cell(o, 2, '.2f')} | "
                  f"{cell(o, 3, '.3f')} | {cell(o, 4, '.2f')} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
