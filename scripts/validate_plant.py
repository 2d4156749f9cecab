"""Validation figures of the MuJoCo plant (the experiments of tests/test_plant.py, drawn).

    python scripts/validate_plant.py --out DIR     (figures into DIR)
    python scripts/validate_plant.py --write       (docs/figures/plant-*.png)

Writes plant-ideal-vs-kinematic.png, plant-sav-vs-bicycle.png, plant-servo.png and
plant-drive.png, and prints the agreement figures.
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from mpc.vehicle import SAV
from testbed.output.docblocks import output_options
from testbed.plant import Plant
from testbed.plant.lowlevel import SteeringServo
from testbed.plant.validation import kinematic_model, run_openloop, steering_step


def ideal_vs_kinematic(out: Path) -> None:
    p = Plant("ideal")
    dt = p.control_period_s
    tt = np.arange(100) * dt
    cmds = np.column_stack([np.zeros(100), 0.12 * np.cos(0.6 * tt)])
    tr = run_openloop(p, cmds, v0=0.5)
    ref = kinematic_model(tr.t, cmds, np.array([0, 0, 0, 0.5, 0]), SAV.wheelbase_m, dt)
    sav = run_openloop(Plant("sav"), cmds, v0=0.5)
    err = np.hypot(tr.x - ref[:, 0], tr.y - ref[:, 1])
    dist = np.concatenate([[0], np.cumsum(np.hypot(np.diff(tr.x), np.diff(tr.y)))])
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    ax[0].plot(ref[:, 0], ref[:, 1], "k--", label="kinematic model (eq. 2, scipy)")
    ax[0].plot(tr.x, tr.y, color="tab:blue", label="MuJoCo, ideal preset")
    ax[0].plot(sav.x, sav.y, color="tab:red", alpha=0.7, label="MuJoCo, sav preset")
    ax[0].set_aspect("equal")
    ax[0].set_xlabel("x (m)")
    ax[0].set_ylabel("y (m)")
    ax[0].legend(fontsize=8)
    ax[0].set_title("0.5 m/s, delta = 0.2 sin(0.6 t) rad, 10 s")
    ax[1].plot(tr.t, 100 * err / np.maximum(dist, 1e-9), color="tab:blue")
    ax[1].axhline(2.0, color="k", ls=":", label="bound: 2 % of the distance")
    ax[1].set_ylim(0, 2.5)
    ax[1].set_xlabel("t (s)")
    ax[1].set_ylabel("position error / distance travelled (%)")
    ax[1].legend(fontsize=8)
    fig.savefig(out / "plant-ideal-vs-kinematic.png", dpi=100)
    plt.close(fig)
    print(f"ideal vs eq. 2: final error {err[-1] * 1e3:.1f} mm over {dist[-1]:.2f} m "
          f"({100 * err[-1] / dist[-1]:.2f} %)")


def sav_vs_bicycle(out: Path) -> None:
    fig, ax = plt.subplots(2, 3, figsize=(13, 6), sharex=True, constrained_layout=True)
    for j, v in enumerate((0.75, 1.0, 1.5)):
        sr = steering_step(v)
        tr = sr.trace
        kin = tr.v * np.tan(tr.delta) / SAV.wheelbase_m
        ax[0, j].plot(tr.t, kin, "k:", label="kinematic v tan(delta)/L")
        ax[0, j].plot(tr.t, sr.r_model, "k--", label="identified bicycle (VEHICLE.md)")
        ax[0, j].plot(tr.t, tr.r, color="tab:red", alpha=0.8, label="MuJoCo, sav")
        ax[1, j].plot(tr.t, sr.v_y_model, "k--")
        ax[1, j].plot(tr.t, tr.v_y, color="tab:red", alpha=0.8)
        ax[0, j].set_title(f"steering step 0.1 rad at {v} m/s")
        ax[1, j].set_xlabel("t (s)")
        settled = tr.t >= sr.settle_from_s
        er = np.abs(tr.r - sr.r_model)[settled].max() / np.abs(sr.r_model[settled]).max()
        ev = np.abs(tr.v_y - sr.v_y_model)[settled].max() / np.abs(sr.v_y_model[settled]).max()
        print(f"sav vs bicycle at {v} m/s: settled yaw rate {100 * er:.2f} %, v_y {100 * ev:.2f} %"
              f"; understeer: yaw rate {tr.r[-1]:.3f} vs kinematic {kin[-1]:.3f} rad/s")
    ax[0, 0].set_ylabel("yaw rate r (rad/s)")
    ax[1, 0].set_ylabel("lateral velocity v_y at CoG (m/s)")
    ax[0, 0].legend(fontsize=8)
    fig.savefig(out / "plant-sav-vs-bicycle.png", dpi=100)
    plt.close(fig)


def servo(out: Path) -> None:
    p = Plant("sav")
    prm = p.servo.p
    dt = p.dt
    fig, ax = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    for w, label in ((0.5, "0.05 rad step command (0.1 s at 0.5 rad/s)"),
                     (3.0, "0.3 rad at the 3 rad/s rate limit")):
        s = SteeringServo(prm, dt)
        n = round(0.8 / dt)
        steps = round(0.1 / dt)
        d = [s.step(w if k < steps else 0.0) for k in range(n)]
        sp = np.minimum(np.arange(1, n + 1) * dt, 0.1) * w
        t = np.arange(1, n + 1) * dt
        ax[0].plot(t, sp, ":", label=f"set point: {label}")
        ax[0].plot(t, d, label="servo output")
    ax[0].axvline(prm.delay_s, color="k", ls="--", lw=1, label=f"input delay {prm.delay_s} s")
    ax[0].set_xlabel("t (s)")
    ax[0].set_ylabel("steering angle (rad)")
    ax[0].legend(fontsize=7)
    s = SteeringServo(prm, dt)
    n = round(1.2 / dt)
    d = np.array([s.step(10.0) for _ in range(n)])
    t = np.arange(1, n + 1) * dt
    ax[1].plot(t, d, label="servo output")
    ax[1].plot(t[1:], np.diff(d) / dt, label="rate (rad/s)")
    ax[1].axhline(prm.delta_max_rad, color="k", ls=":", label="angle limit 0.7 rad")
    ax[1].axhline(prm.w_max_radps, color="tab:orange", ls=":", label="rate limit 3 rad/s")
    ax[1].set_xlabel("t (s)")
    ax[1].set_title("command far beyond the limits")
    ax[1].legend(fontsize=7)
    fig.savefig(out / "plant-servo.png", dpi=100)
    plt.close(fig)


def drive(out: Path) -> None:
    p = Plant("sav")
    fig, ax = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    for a in (0.25, 0.5, 1.0, 5.0):
        tr = run_openloop(p, np.column_stack([np.full(25, a), np.zeros(25)]), v0=0.5)
        ax[0].plot(tr.t, tr.v, label=f"command {a} m/s^2")
        if a <= 1.0:
            ax[0].plot(tr.t, np.minimum(0.5 + a * tr.t, p.drive.p.top_speed_mps), "k:", lw=0.8)
    ax[0].set_xlabel("t (s)")
    ax[0].set_ylabel("speed (m/s)")
    ax[0].set_title("acceleration from 0.5 m/s (dotted: the command integrated)")
    ax[0].legend(fontsize=8)
    cmds = np.zeros((80, 2))
    cmds[:30, 0] = 0.5
    cmds[40:, 0] = -1.0
    tr = run_openloop(p, cmds, v0=0.0)
    ax[1].plot(tr.t, tr.v, label="speed (m/s)")
    ax[1].plot(tr.t[:-1], cmds[:, 0], drawstyle="steps-post", label="commanded a (m/s^2)")
    ax[1].axhline(0, color="k", lw=0.5)
    ax[1].set_xlabel("t (s)")
    ax[1].set_title("from rest, accelerate, brake: it stops and does not reverse")
    ax[1].legend(fontsize=8)
    fig.savefig(out / "plant-drive.png", dpi=100)
    plt.close(fig)


def timestep_convergence() -> None:
    """The same manoeuvre at the MJCF's 2 ms step and at 1 ms: how much the result moves."""
    import tempfile

    from testbed.plant import default_mjcf

    text = default_mjcf().read_text()
    assert 'timestep="0.002"' in text
    with tempfile.TemporaryDirectory() as tmp:
        fine = Path(tmp) / "car_1ms.xml"
        fine.write_text(text.replace('timestep="0.002"', 'timestep="0.001"'))
        for v in (0.75, 1.5):
            cmds = np.zeros((40, 2))
            cmds[0, 1] = 1.0
            cmds[:, 0] = 0.2 * np.sin(np.arange(40) * 0.2)
            a = run_openloop(Plant("sav"), cmds, v0=v)
            b = run_openloop(Plant("sav", mjcf=fine), cmds, v0=v)
            dp = np.hypot(a.x - b.x, a.y - b.y).max()
            dr = np.abs(a.r - b.r).max() / np.abs(b.r).max()
            print(f"timestep 2 ms vs 1 ms at {v} m/s over 4 s: position {dp * 1e3:.1f} mm, "
                  f"yaw rate {100 * dr:.2f} %, speed {np.abs(a.v - b.v).max() * 1e3:.2f} mm/s")


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    output_options(ap, "docs/figures/plant-*.png")
    args = ap.parse_args(argv)
    if args.write:  # the tracked numbers are the pinned set's (constraints.txt)
        from testbed.output.provenance import require_pinned

        require_pinned("scripts/validate_plant.py --write")
    out = Path(__file__).resolve().parents[1] / "docs" / "figures" if args.write else args.out
    out.mkdir(parents=True, exist_ok=True)
    timestep_convergence()
    ideal_vs_kinematic(out)
    sav_vs_bicycle(out)
    servo(out)
    drive(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
