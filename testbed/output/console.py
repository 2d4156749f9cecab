"""What the commands print about a run: the table (every column with its unit), what its
counters count, the time ratios to the LPV MPC, and the progress bar (stderr)."""

from __future__ import annotations

import sys
import textwrap

# Below a nanometre, a nanoradian or a nano-whatever in SI units a value is the floats' noise
# (4.81e-21 m of lateral error on the ideal plant), not a measurement: it prints as 0.
NOISE_FLOOR_SI = 1e-9


def _fmt(v, scale=1.0, digits=4):
    """``v`` (SI) times ``scale`` to ``digits`` significant digits; "-" for None, "0" under
    :data:`NOISE_FLOOR_SI`."""
    if v is None:
        return "-"
    if abs(v) < NOISE_FLOOR_SI:
        return "0"
    return f"{v * scale:.{digits}g}"


RUN_COLUMNS = ("controller", "status", "e_y rms/max (cm)", "e_psi rms/max (rad)",
               "v err rms/max (m/s)", "solve med/p95/max (ms)", "step med/p95/max (ms)",
               "step cpu med (ms)", "fail", "miss", "da (m/s²), dw (rad/s)")


def _ratio_baseline(names: list[str]) -> str | None:
    """The controller the others' times are divided by: ``lpv``, else the first LPV variant."""
    if "lpv" in names:
        return "lpv"
    return next((n for n in names if n.startswith("lpv")), None)


def beyond_plant(summary: dict) -> dict[str, str]:
    """What the plant cannot give that the run's reference asks, by kind ("grip",
    "steering"): summary.json's warnings of testbed.grip. The one reading of them that the
    table, the figures' titles, the replay and a campaign's records share."""
    out = {}
    for k in ("grip", "steering"):
        warning = summary[k].get("warning") if isinstance(summary.get(k), dict) else None
        if warning:
            out[k] = warning
    return out


def reference_caveats(summary: dict) -> list[str]:
    """The warnings of :func:`beyond_plant`: every status of the run is read against them."""
    return list(beyond_plant(summary).values())


def print_run_table(summary: dict) -> None:
    """The run's table (every column with its unit), what the counters count, and the time
    ratios to the LPV MPC (the paper's headline figure is the NMPC / LPV MPC ratio). On a
    reference that asks more than the plant gives (:func:`reference_caveats`), every status
    carries a ``*`` and the table says why: a car that "completed" a turn no steady turn of
    it follows did not track that reference."""
    caveats = reference_caveats(summary)
    mark = "*" if caveats else ""
    rows = []
    for n, c in summary["controllers"].items():
        ey, ep, ev = c["lateral_error_m"], c["heading_error_rad"], c["speed_error_mps"]
        so, st = c["solve_time_ms"], c["step_time_ms"]
        sm = c.get("command_smoothness", {})
        rows.append([
            n, c["status"] + mark, f"{_fmt(ey['rms'], 100, 3)}/{_fmt(ey['max'], 100, 3)}",
            f"{_fmt(ep['rms'], 1, 3)}/{_fmt(ep['max'], 1, 3)}",
            f"{_fmt(ev['rms'], 1, 3)}/{_fmt(ev['max'], 1, 3)}",
            f"{_fmt(so['median'], 1, 3)}/{_fmt(so['p95'], 1, 3)}/{_fmt(so['max'], 1, 3)}",
            f"{_fmt(st['median'], 1, 3)}/{_fmt(st['p95'], 1, 3)}/{_fmt(st['max'], 1, 3)}",
            _fmt(c.get("step_cpu_ms", {}).get("median"), 1, 3),
            str(c["solver_failures"]), str(c["deadline_misses"]),
            f"{_fmt(sm.get('a_change_rms_max_mps2'), 1, 2)}, "
            f"{_fmt(sm.get('w_change_rms_max_radps'), 1, 2)}",
        ])
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(RUN_COLUMNS)]

    def line(cells):
        return "  ".join(c.ljust(w) if i < 2 else c.rjust(w)
                         for i, (c, w) in enumerate(zip(cells, widths, strict=True))).rstrip()

    print(line(RUN_COLUMNS))
    for r, c in zip(rows, summary["controllers"].values(), strict=True):
        print(line(r))
        if c.get("error"):
            print(f"{'':{widths[0]}s}  {c['error']}")
    ts_ms = 1e3 * summary.get("control_period_s", 0.1)
    print(textwrap.fill(
        f"solve, step: wall time (time.perf_counter, inside the controller); step cpu: the "
        f"step's CPU time (time.thread_time around it, the numerical libraries on one thread); "
        f"fail: steps whose solve returned no usable solution (a fallback was applied); miss: "
        f"steps whose whole controller step took longer than the {ts_ms:g} ms control period; "
        f"da, dw: the largest RMS over 2 s of the per-period change of a and w_delta", 100))
    for line_ in ratio_lines(summary):
        print(line_)
    for w in caveats:
        print(textwrap.fill(f"*: every status is on a reference beyond this plant: {w}", 100))


def _why_no_ratio(n: str, c: dict, base: str, b: dict) -> str | None:
    """Why the times of ``n`` and ``base`` do not compare like with like, or None: a controller
    that was lost or failed, or that ran fewer steps (95 % or less of the other's: a
    different stretch of the reference, or the fallbacks' steps)."""
    for name, x in ((n, c), (base, b)):
        if x["status"] in ("lost", "failed"):
            return f"{name} {x['status']} after {x['steps']} steps"
    if not (c["steps"] and b["steps"]):
        return "no steps"
    if min(c["steps"], b["steps"]) < 0.95 * max(c["steps"], b["steps"]):
        return f"{n} ran {c['steps']} steps, {base} {b['steps']}"
    return None


def ratio_lines(summary: dict) -> list[str]:
    """The time ratios of each controller to the LPV MPC: the step's CPU time (medians) with
    the wall time beside it, and the optimisation time (wall; medians and means). Only between
    runs that compare like with like (:func:`_why_no_ratio` says why not); the paper's 7x
    belongs to the NMPC / LPV MPC line alone."""
    names = list(summary["controllers"])
    base = _ratio_baseline(names)
    if base is None or len(names) < 2:
        return []
    b = summary["controllers"][base]
    out = []
    for n in names:
        if n == base:
            continue
        c = summary["controllers"][n]
        why = _why_no_ratio(n, c, base, b)
        if why is not None:
            out.append(f"{n} / {base} time: no ratio ({why})")
            continue
        parts = []
        cpu_n, cpu_b = c.get("step_cpu_ms", {}), b.get("step_cpu_ms", {})
        if cpu_n.get("median") is not None and cpu_b.get("median"):
            parts.append(f"step CPU {cpu_n['median'] / cpu_b['median']:.3g}x")
        for key, what in (("step_time_ms", "step wall"), ("solve_time_ms", "solve wall")):
            num, den = c[key], b[key]
            if den["median"] and den["mean"] and num["median"] is not None:
                parts.append(f"{what} {num['median'] / den['median']:.3g}x "
                             f"(means {num['mean'] / den['mean']:.3g}x)")
        if parts:
            paper = ("; the paper: NMPC / LPV MPC optimisation time 7x (means)"
                     if n == "nmpc" and base == "lpv" else "")
            out.append(f"{n} / {base} time, medians: {', '.join(parts)}{paper}")
    return out


class _Bar:
    """Simulated time out of the reference's duration, on stderr (tqdm; off on a pipe)."""

    def __init__(self, total_s: float, desc: str, ts: float) -> None:
        from tqdm import tqdm

        self._ts = ts
        self._t = tqdm(total=round(total_s, 1), desc=desc, file=sys.stderr, leave=False,
                       disable=None, mininterval=0.5,
                       bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s "
                                  "simulated [{elapsed}<{remaining}]")

    def update(self, k: int) -> None:
        t = round(k * self._ts, 1)
        if t > self._t.total:  # a car still short of the end, in the run's slack
            self._t.total = t
        self._t.update(t - self._t.n)

    def close(self) -> None:
        self._t.close()


def progress_bar(total_s: float, names: list[str], ts: float):
    """A progress bar for runs that last more than a few seconds."""
    if total_s * len(names) < 20.0:
        return None
    return _Bar(total_s, ",".join(names), ts)


class _SweepBar:
    """Runs of a campaign: done, failed, running and the time left, on stderr (off on a pipe).
    The counts are the bar's description: tqdm's ``{postfix}`` field starts with a comma of
    its own."""

    def __init__(self, total: int, running: int, file=None) -> None:
        from tqdm import tqdm

        self._running = running
        self._t = tqdm(total=total, unit="run", file=file or sys.stderr,
                       disable=None if file is None else False, mininterval=0.5, smoothing=0.1,
                       bar_format="runs: {n}/{total} done |{bar}| {desc} "
                                  "[{elapsed}<{remaining}, {rate_fmt}]")
        self.update(0, 0)

    def update(self, n: int, failed: int) -> None:
        self._t.update(n)
        left = self._t.total - self._t.n
        self._t.set_description_str(f"{failed} failed, {min(left, self._running)} running",
                                    refresh=False)

    def line(self) -> str:
        """The bar as it is drawn now."""
        return str(self._t)

    def close(self) -> None:
        self._t.close()


class _StepsBar:
    """Steps done out of a known number, with the time left, on stderr (off on a pipe)."""

    def __init__(self, total: int, desc: str, unit: str) -> None:
        from tqdm import tqdm

        self._t = tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, disable=None,
                       mininterval=0.5, leave=False,
                       bar_format="{desc}: {percentage:3.0f}%|{bar}| {n}/{total} {unit} "
                                  "[{elapsed}<{remaining}]")

    def update(self, n: int = 1) -> None:
        self._t.update(n)

    def close(self) -> None:
        self._t.close()


def steps_progress(total: int, desc: str, unit: str = "steps"):
    """A progress bar of ``total`` steps (`testbed bench`'s recording and timing)."""
    return _StepsBar(total, desc, unit)


def sweep_progress(total: int, running: int):
    """The progress bar of `testbed sweep` over ``total`` runs on ``running`` workers."""
    return _SweepBar(total, running)


__all__ = ["RUN_COLUMNS", "beyond_plant", "print_run_table", "progress_bar", "reference_caveats",
           "steps_progress", "sweep_progress"]
