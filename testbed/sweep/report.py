"""A campaign's tables and report, rebuilt from its records (`testbed sweep report DIR`).

From ``cells.json`` (the cells and their factors) and ``runs/<hash>.json`` (one record per cell
that ended), written whole each time (testbed.output.atomic):

- ``results.csv``: a row per cell and controller: the cell's hash and factors, the controller,
  its status, what the reference asks beyond the plant (``beyond_plant``: grip, steering) and
  every summary figure (units in the column names), the run's wall time, the
  worker, the error, and the `testbed run` command that repeats the cell alone;
- ``report.md`` with ``figures/``: the success rate per controller, and across each swept
  factor; max e_y, max e_psi and the median solve and step times per controller against each factor
  (box plots); the ten worst runs with their commands; the campaign's wall time, runs per
  minute and workers (``sessions.json``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from testbed.output.atomic import write_csv, write_text
from testbed.output.csvio import InputError, read_json
from testbed.output.outdir import SWEEP_RECORDS as RUNS
from testbed.sweep.records import read_records

METRICS = (  # results.csv column (its unit in its name), the path in a run's summary
    ("e_y_rms_m", ("lateral_error_m", "rms")), ("e_y_max_m", ("lateral_error_m", "max")),
    ("e_psi_rms_rad", ("heading_error_rad", "rms")),
    ("e_psi_max_rad", ("heading_error_rad", "max")),
    ("v_err_rms_mps", ("speed_error_mps", "rms")), ("v_err_max_mps", ("speed_error_mps", "max")),
    ("a_change_rms_max_mps2", ("command_smoothness", "a_change_rms_max_mps2")),
    ("w_change_rms_max_radps", ("command_smoothness", "w_change_rms_max_radps")),
    ("a_hf_share", ("command_smoothness", "a_hf_share")),
    ("w_hf_share", ("command_smoothness", "w_hf_share")),
    ("solve_median_ms", ("solve_time_ms", "median")), ("solve_p95_ms", ("solve_time_ms", "p95")),
    ("solve_max_ms", ("solve_time_ms", "max")), ("step_median_ms", ("step_time_ms", "median")),
    ("step_p95_ms", ("step_time_ms", "p95")), ("step_max_ms", ("step_time_ms", "max")),
    ("step_cpu_median_ms", ("step_cpu_ms", "median")), ("step_cpu_p95_ms", ("step_cpu_ms", "p95")),
    ("solver_failures", ("solver_failures",)), ("deadline_misses", ("deadline_misses",)),
    ("steps", ("steps",)),
)


def _get(d: dict, path: tuple):
    for k in path:
        if not isinstance(d, dict) or k not in d:
            return ""
        d = d[k]
    return "" if d is None else d


def _load_cells(load: object) -> list:
    """results.csv's ``cpus``, ``load_start`` and ``load_end``: the worker's CPUs and its
    machine's 1-minute load average where the cell's run started and ended
    (testbed.output.provenance.machine_load); empty for a record without them (a failed
    task, an older version)."""
    if not isinstance(load, dict):
        return ["", "", ""]
    ends = [load.get(k) for k in ("start", "end")]
    return [load.get("cpus", ""),
            *(round(float(e[0]), 2) if isinstance(e, list) and e else "" for e in ends)]


def load(out: Path) -> tuple[dict, list[dict], list[dict]]:
    """(cells.json, the records that prove themselves (:func:`read_records`), the sessions)
    of a campaign folder."""
    cells = read_cells(out)
    records, _ = read_records(out, cells)
    return cells, records, _sessions(out)


def _sessions(out: Path) -> list:
    if (out / "sessions.json").is_file():
        try:
            return json.loads((out / "sessions.json").read_text())
        except (OSError, ValueError):
            pass
    return []


def read_cells(out: Path) -> dict:
    """cells.json, held to its shape (a list of cells, each with its hash, factors and
    experiment): a damaged one is one line, exit 2."""
    cells_path = out / "cells.json"
    if not cells_path.is_file():
        raise InputError(f"{out}: not a campaign folder (no cells.json)")
    from testbed.sweep.campaign import CELLS_JSON_BYTES

    cells = read_json(cells_path, CELLS_JSON_BYTES)
    ok = (isinstance(cells, dict) and isinstance(cells.get("cells"), list)
          and isinstance(cells.get("controllers"), list)
          and all(isinstance(c, dict) and isinstance(c.get("hash"), str)
                  and isinstance(c.get("factors"), dict) and isinstance(c.get("experiment"), dict)
                  for c in cells["cells"]))
    if not ok:
        raise InputError(f"{cells_path}: not a campaign's cells (a list of cells with their "
                         f"hash, factors and experiment)")
    return cells


def header(cells: dict) -> list[str]:
    """results.csv's header (module docstring)."""
    factor_cols = list(cells["cells"][0]["factors"]) if cells["cells"] else []
    return ["hash", *factor_cols, "controller", "status", "beyond_plant",
            *(m for m, _ in METRICS), "wall_s", "cpus", "load_start", "load_end", "worker",
            "code", "error", "command"]


def cell_rows(cell: dict, rec: dict, names: list[str], command: str) -> list[list]:
    """The rows of one cell's record: one per controller (module docstring)."""
    from testbed.sweep.campaign import number_text
    from testbed.sweep.records import record_source

    factors = [number_text(v) for v in cell["factors"].values()]
    out = []
    for name in names:
        c = rec.get("controllers", {}).get(name)
        status = c["status"] if c else "failed"
        error = (c.get("error", "") if c else rec.get("error", "")) or ""
        metrics = [_get(c, path) if c else "" for _, path in METRICS]
        beyond = "+".join(rec.get("beyond_plant", []))  # "grip", "steering", "grip+steering"
        out.append([rec["hash"], *factors, name, status, beyond, *metrics,
                    round(float(rec.get("wall_s", 0.0)), 3), *_load_cells(rec.get("load")),
                    rec.get("worker", ""), record_source(rec)[:12], error, command])
    return out


def command_of(cell: dict) -> str:
    """The `testbed run` line that repeats a cell alone."""
    from testbed.experiment import Experiment, command_line

    return command_line(Experiment.from_dict(cell["experiment"]))


def rows_on_disk(out: Path, cells: dict, only: set[str] | None = None
                 ) -> tuple[list[str], list[list]]:
    """results.csv's header and rows from the records on disk that prove themselves (of the
    cells ``only``, if given), in the campaign's order, reading one record at a time."""
    from testbed.sweep.records import iter_records

    table = []
    for cell, _, rec, _ in iter_records(out, cells):
        if rec is not None and (only is None or cell["hash"] in only):
            table += cell_rows(cell, rec, cells["controllers"], command_of(cell))
    return header(cells), table


def write_results(out: Path, cells: dict) -> tuple[list[str], list[list]]:
    """results.csv (and results.parquet where pyarrow is installed) from the records."""
    head, table = rows_on_disk(out, cells)
    write_csv(out / "results.csv", head, table)
    _parquet(out / "results.parquet", head, table)
    return head, table


class ResultsLog:
    """results.csv appended a record at a time while a campaign runs: each finished cell's
    rows are on disk as it is stored (the end of the session rewrites the file in the
    campaign's order, testbed.sweep.engine)."""

    def __init__(self, out: Path, cells: dict, kept: set[str]) -> None:
        """Start from a results.csv that holds exactly the records ``kept`` (the hashes the
        session keeps): the file is rewritten from them unless it already does."""
        self.path = out / "results.csv"
        self.cells = cells
        self.by_hash = {c["hash"]: c for c in cells["cells"]}
        if not self._holds(header(cells), kept):
            write_csv(self.path, *rows_on_disk(out, cells, kept))

    def _holds(self, head: list[str], hashes: set[str]) -> bool:
        import csv

        try:
            raw = self.path.read_bytes()
        except OSError:
            return False
        if not raw.endswith(b"\n"):
            return False  # cut in the middle of a row (the last session was killed)
        reader = csv.reader(raw.decode("utf-8", "replace").splitlines())
        if next(reader, None) != head:
            return False
        seen = [r[0] for r in reader if r]
        n = len(self.cells["controllers"])
        return len(seen) == n * len(hashes) and set(seen) == hashes

    def finish(self, recorded: set[str]) -> tuple[list[str], list[list]] | None:
        """At the session's end: results.csv's rows put in the campaign's order, when the file
        holds exactly the rows of ``recorded`` (every record kept and stored); its header and
        rows (as text), or None when it does not (then it is made from the records,
        :func:`rebuild`). Sorting the rows it has costs a fraction of remaking them."""
        import csv

        head = header(self.cells)
        try:
            with open(self.path, newline="", encoding="utf-8") as f:
                reader = csv.reader(f)
                if next(reader, None) != head:
                    return None
                table = [r for r in reader if r]
        except (OSError, UnicodeDecodeError, csv.Error):
            return None
        n = len(self.cells["controllers"])
        if len(table) != n * len(recorded) or {r[0] for r in table} != recorded:
            return None
        order = {h: k for k, h in enumerate(self.by_hash)}
        names = {c: k for k, c in enumerate(self.cells["controllers"])}
        j = head.index("controller")
        table.sort(key=lambda r: (order.get(r[0], len(order)), names.get(r[j], n)))
        write_csv(self.path, head, table)  # the same bytes as made from the records
        _parquet(self.path.with_suffix(".parquet"), head, table)
        return head, table

    def add(self, rec: dict, command: str | None = None) -> None:
        """Append a record's rows; ``command`` is its cell's `testbed run` line when the
        caller has it (else made from cells.json)."""
        import csv

        cell = self.by_hash[rec["hash"]]
        table = cell_rows(cell, rec, self.cells["controllers"], command or command_of(cell))
        with open(self.path, "a", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            for r in table:
                w.writerow([f"{x:.9g}" if isinstance(x, float) else x for x in r])


def _number(v) -> float | None:
    """A table cell as a number (a float, an int, or text that reads as one), or None (words,
    booleans: a column of them stays text)."""
    if isinstance(v, bool):
        return None
    if isinstance(v, int | float):
        return float(v)
    try:
        return float(v) if str(v).strip().lower() not in ("true", "false", "nan", "inf",
                                                            "-inf", "infinity") else None
    except ValueError:
        return None


def _parquet(path: Path, head: list[str], table: list[list]) -> None:
    """results.csv's table as Parquet, for pandas and polars (only with pyarrow, the
    ``parquet`` extra; a column of numbers is float64 with nulls for the empty cells, any
    other a string column)."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return
    cols = {}
    for j, name in enumerate(head):
        vals = [r[j] for r in table]
        nums = [_number(v) for v in vals if v != ""]
        if nums and all(x is not None for x in nums):
            cols[name] = pa.array([None if v == "" else _number(v) for v in vals], pa.float64())
        else:
            cols[name] = pa.array(["" if v is None else str(v) for v in vals], pa.string())
    from testbed.output.atomic import atomic_open

    with atomic_open(path, "wb") as f:
        pq.write_table(pa.table(cols), f)


def rebuild(out: Path, figures: bool = True, rows_: tuple | None = None) -> Path:
    """Write results.csv and report.md (with figures) from what is on disk (or from the rows
    ``rows_`` a session has just put in order, ResultsLog.finish); the report."""
    cells = read_cells(out)
    head, table = rows_ if rows_ is not None else write_results(out, cells)
    return _report(out, cells, head, table, _sessions(out), figures)


# ---------------------------------------------------------------------- the report
def _num(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _report(out: Path, cells: dict, header: list[str], table: list[list], sessions: list,
            figures: bool) -> Path:
    col = {h: i for i, h in enumerate(header)}
    names = cells["controllers"]
    n_cells = len(cells["cells"])
    n_rec = len({r[0] for r in table})
    lines = [f"# Campaign {cells.get('name', '')}", ""]
    wall = sum(float(s.get("wall_s", 0.0)) for s in sessions)
    ran = sum(int(s.get("ran", 0)) for s in sessions)
    workers = sorted({s.get("workers") for s in sessions if s.get("workers")})
    lines.append(f"{n_rec} of {n_cells} cells recorded ({n_rec * len(names)} runs of "
                 f"{', '.join(names)} in lockstep); {len(sessions)} session(s), {wall:.1f} s "
                 f"of wall time, {60.0 * ran / wall if wall else 0.0:.1f} cells per minute, "
                 f"workers {', '.join(map(str, workers)) or 'none'}.")
    beyond = {r[0] for r in table if r[col["beyond_plant"]]}
    if beyond:
        lines += ["", f"{len(beyond)} of these cells ask more than the plant gives (its grip or "
                  f"steering, testbed.grip; column `beyond_plant`): their statuses in the "
                  f"worst runs carry a `*`, and a car that \"completed\" one did not track "
                  f"that reference."]
    lines += ["", "## Success rate", "", "| controller | completed | lost | failed | other |",
              "|---|---|---|---|---|"]
    for n in names:
        st = [r[col["status"]] for r in table if r[col["controller"]] == n]
        k = len(st) or 1
        counts = [sum(s == x for s in st) for x in ("completed", "lost", "failed")]
        other = len(st) - sum(counts)
        lines.append(f"| {n} | " + " | ".join(f"{c} ({100.0 * c / k:.0f} %)" for c in
                                              [*counts, other]) + " |")
    swept = [f for f in cells.get("factors", []) if f in col]
    views = {}
    for f in swept:
        view = _view(f, table, col[f])
        if view is None:
            n_values = len({r[col[f]] for r in table})
            lines += ["", f"### {f}", "", f"{n_values} values: no table or figure against it "
                      f"(more than {MAX_VALUES}, and not numbers to group)."]
            continue
        views[f] = view
        values, group = view
        lines += ["", f"### Completed share against {f}", "",
                  "| " + f + " | " + " | ".join(names) + " |",
                  "|---" * (len(names) + 1) + "|"]
        counts: dict[tuple, list[int]] = {}
        for r in table:
            c = counts.setdefault((r[col["controller"]], group(r)), [0, 0])
            c[0] += r[col["status"]] == "completed"
            c[1] += 1
        for v in values:
            cells_v = [f"{counts.get((n, v), [0, 0])[0]}/{counts.get((n, v), [0, 0])[1]}"
                       for n in names]
            lines.append(f"| {_fmt(v)} | " + " | ".join(cells_v) + " |")
    if figures and table:
        figs = _figures(out, views, names, table, col, cells.get("labels", {}))
        if figs:
            lines += ["", "## Figures", ""]
            lines += [f"![{p.stem}](figures/{p.name})" for p in figs]
    worst = sorted(table, key=lambda r: (r[col["status"]] == "completed",
                                         -_num(r[col["e_y_max_m"]])
                                         if not math.isnan(_num(r[col["e_y_max_m"]])) else 0.0))
    lines += ["", "## The ten worst runs", "",
              "Failed and lost runs first, then the largest max e_y; each line's command runs "
              "that cell alone.", "", "| controller | status | max e_y (cm) | factors | error |",
              "|---|---|---|---|---|"]
    fcols = swept or list(header[1:col["controller"]])  # what differs between the cells
    commands = []
    for r in worst[:10]:
        ey = _num(r[col["e_y_max_m"]])
        fac = ", ".join(f"{h}={_fmt(r[col[h]])}" for h in fcols if r[col[h]] != "")
        err = str(r[col["error"]]).replace("|", "/")[:120]
        mark = "*" if r[col["beyond_plant"]] else ""
        lines.append(f"| {r[col['controller']]} | {r[col['status']]}{mark} | "
                     f"{'' if math.isnan(ey) else f'{100 * ey:.2f}'} | {fac} | {err} |")
        commands.append(r[col["command"]])
    if commands:
        lines += ["", "```", *dict.fromkeys(commands), "```"]
    path = out / "report.md"
    write_text(path, "\n".join(lines) + "\n")
    return path


MAX_VALUES = 24  # a factor with more values is grouped (numbers) or left out of the figures
GROUPS = 10


def _view(f: str, table: list[list], j: int):
    """(the values to show, the value of a row) of a factor in the tables and figures: its
    own values, up to MAX_VALUES; beyond, numbers grouped into GROUPS ranges of as many rows
    each (Monte Carlo draws); None for many values that are not numbers, or seeds and draw
    indices, whose order means nothing."""
    values = sorted({r[j] for r in table}, key=_sort_key)
    if len(values) <= MAX_VALUES:
        return values, lambda r: r[j]
    nums = [_num(v) for v in values]
    if f in ("seed", "sample") or any(math.isnan(x) for x in nums):
        return None
    edges = [nums[min(len(nums) - 1, (k * len(nums)) // GROUPS)] for k in range(GROUPS)]
    edges.append(nums[-1])
    labels = [f"{edges[k]:.3g}–{edges[k + 1]:.3g}" for k in range(GROUPS)]

    def group(r):
        x = _num(r[j])
        k = max(i for i in range(GROUPS) if edges[i] <= x) if x >= edges[0] else 0
        return labels[k]

    return labels, group


def _sort_key(v):
    """Words before numbers (latency ``none`` and ``measured`` before ``60``), numbers by
    value."""
    x = _num(v)
    return (1, x, "") if not math.isnan(x) else (0, 0.0, str(v))


def _fmt(v) -> str:
    from testbed.sweep.campaign import number_text

    return str(number_text(v))  # as results.csv writes it: 1.0, not 1


def _figures(out: Path, views: dict, names: list[str], table: list[list], col: dict,
             short: dict | None = None) -> list[Path]:
    """One figure per swept factor: completed share, max e_y, max e_psi and the median solve
    and step times of each controller against the factor's values (a parameter's trade of
    tracking against computation in one row)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from testbed.output.atomic import save_figure

    folder = out / "figures"
    folder.mkdir(exist_ok=True)
    paths = []
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for f in views or ["controller"]:
        values, group = views[f] if f != "controller" else ([""], lambda r: "")
        groups: dict[tuple, list] = {}  # (controller, value): its rows, grouped once
        for r in table:
            groups.setdefault((r[col["controller"]], group(r)), []).append(r)
        fig, axes = plt.subplots(1, 5, figsize=(18.5, 3.8))
        width = 0.8 / max(len(names), 1)
        for i, n in enumerate(names):
            pos = [k + (i - (len(names) - 1) / 2) * width for k in range(len(values))]
            share, ey, ep, sv, st = [], [], [], [], []
            for v in values:
                rs = groups.get((n, v), [])
                share.append(100.0 * sum(r[col["status"]] == "completed" for r in rs)
                             / max(len(rs), 1))
                ok = [r for r in rs if r[col["status"]] == "completed"]
                ey.append([100.0 * _num(r[col["e_y_max_m"]]) for r in ok])
                ep.append([_num(r[col["e_psi_max_rad"]]) for r in ok])
                sv.append([_num(r[col["solve_median_ms"]]) for r in ok])
                st.append([_num(r[col["step_median_ms"]]) for r in ok])
            c = colours[i % len(colours)]
            axes[0].bar(pos, share, width=width, color=c, label=n)
            for ax, data in zip(axes[1:], (ey, ep, sv, st), strict=True):
                keep = [(p, d) for p, d in zip(pos, data, strict=True) if d]
                if keep:
                    ax.boxplot([d for _, d in keep], positions=[p for p, _ in keep],
                               widths=width * 0.8, patch_artist=True,
                               boxprops={"facecolor": c, "alpha": 0.5}, medianprops={"color": c},
                               flierprops={"markeredgecolor": c, "markersize": 3},
                               manage_ticks=False)
        # A factor's short labels where the campaign has them (a reference file's path and
        # options shortened, testbed.sweep.campaign), slanted when long or many.
        labels = [str((short or {}).get(f, {}).get(str(v), _fmt(v))) for v in values]
        slant = len(values) > 6 or sum(len(t) for t in labels) > 60
        for ax, title in zip(axes, ("completed (%)", "max e_y (cm)", "max e_ψ (rad)",
                                    "median solve time, wall (ms)", "median step time, wall (ms)"),
                            strict=True):
            ax.set_xticks(range(len(values)), labels, rotation=35 if slant else 0,
                          ha="right" if slant else "center", fontsize=8 if slant else 10)
            ax.set_title(title, fontsize=10)
            ax.set_xlabel(f if f != "controller" else "")
            ax.grid(axis="y", alpha=0.3)
        # Room above the 100 % bars for the legend, which would hide them anywhere below.
        axes[0].set_ylim(0, 128)
        axes[0].set_yticks(range(0, 101, 20))
        axes[3].set_yscale("log")
        axes[4].set_yscale("log")
        axes[0].legend(fontsize=8, loc="upper center", ncol=min(len(names), 3),
                       frameon=False)
        fig.suptitle(f"against {f}: completed runs' figures (each box: the runs at that value)",
                     fontsize=11)
        fig.tight_layout()
        path = folder / f"by_{f}.png"
        save_figure(fig, path, dpi=110)
        plt.close(fig)
        paths.append(path)
    for old in set(folder.glob("by_*.png")) - set(paths):  # a factor no longer drawn
        old.unlink(missing_ok=True)
    return paths


def rebuild_command(out: Path) -> int:
    """`testbed sweep report DIR`: the tables and report from the records that prove
    themselves; each other record is named on stderr, with why."""
    import sys

    for p, why in read_records(out, read_cells(out))[1]:
        print(f"testbed sweep: {p}: {why}; left out (the sweep runs its cell again)",
              file=sys.stderr)
    path = rebuild(out)
    print(f"testbed sweep: {path} and {out / 'results.csv'} rebuilt from {out / RUNS}")
    return 0


__all__ = ["METRICS", "ResultsLog", "cell_rows", "command_of", "header", "load", "read_cells",
           "rebuild", "rebuild_command", "rows_on_disk", "write_results"]
