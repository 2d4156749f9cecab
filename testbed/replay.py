"""Meshcat replays of a run: live (``testbed replay DIR``) or as one standalone HTML file.

The scene holds:
- the reference path;
- one car per controller, in its own colour, with front wheels that steer by their Ackermann
  angles;
- each car's trace.

It is animated at the control rate (10 Hz). Meshcat's server runs as a subprocess bound to
127.0.0.1, its default, and only for the time it takes to build the scene. The HTML it returns
inlines the viewer's JavaScript and the scene, so it opens from disk with no server and no
network.
"""

from __future__ import annotations

import contextlib
import io
import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from testbed.lowlevel import ackermann

CAR_COLOURS = [0x1F77B4, 0xFF7F0E, 0x2CA02C, 0xD62728, 0x9467BD, 0x8C564B, 0xE377C2, 0x7F7F7F]
WHEELBASE, TRACK, WHEEL_R, WHEEL_W = 0.174, 0.087, 0.03182, 0.024


@contextlib.contextmanager
def visualizer() -> Iterator:
    """A meshcat Visualizer with its own server on 127.0.0.1, closed afterwards."""
    import meshcat

    with contextlib.redirect_stdout(io.StringIO()):  # meshcat prints its URL on creation
        vis = meshcat.Visualizer()
    try:
        yield vis
    finally:
        with contextlib.suppress(Exception):
            vis.window.server_proc.kill()
            vis.window.server_proc.wait(timeout=5)


def _pose(x: float, y: float, psi: float, z: float = 0.0) -> np.ndarray:
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0, x], [s, c, 0, y], [0, 0, 1, z], [0, 0, 0, 1.0]])


def build_scene(vis, reference_xy: np.ndarray, runs: dict[str, dict[str, np.ndarray]]) -> None:
    """Draw the reference, the cars and their traces, and set the animation."""
    import meshcat.geometry as g
    from meshcat.animation import Animation

    vis.delete()
    # The viewer orbits the origin: shift the scene so that the reference's centre is there,
    # and put the camera above it, far enough to see all of it (meshcat's camera frame is
    # y-up: its "position" is (side, up, back) from the target).
    lo, hi = reference_xy.min(axis=0), reference_xy.max(axis=0)
    centre = 0.5 * (lo + hi)
    extent = float(max(hi - lo)) + 1.0
    root = vis["replay"]
    root.set_transform(_pose(-float(centre[0]), -float(centre[1]), 0.0))
    vis["/Cameras/default/rotated/<object>"].set_property(
        "position", [0.0, 0.9 * extent, 0.45 * extent])
    vis = root  # everything below lives in the shifted frame
    ref = np.vstack([reference_xy[:, 0], reference_xy[:, 1], np.full(len(reference_xy), 0.002)])
    vis["reference"].set_object(
        g.Line(g.PointsGeometry(ref.astype(np.float32)), g.LineBasicMaterial(color=0x555555))
    )
    for i, (name, d) in enumerate(runs.items()):
        colour = CAR_COLOURS[i % len(CAR_COLOURS)]
        car = vis[f"cars/{name}"]
        car["body"].set_object(g.Box([0.25, 0.09, 0.04]), g.MeshLambertMaterial(color=colour))
        car["body"].set_transform(_pose(WHEELBASE / 2, 0.0, 0.0, 0.045))
        for w, (px, py) in {"fl": (WHEELBASE, TRACK / 2), "fr": (WHEELBASE, -TRACK / 2),
                            "rl": (0.0, TRACK / 2), "rr": (0.0, -TRACK / 2)}.items():
            car[f"wheel_{w}"].set_object(
                g.Cylinder(WHEEL_W, WHEEL_R), g.MeshLambertMaterial(color=0x202020)
            )
            car[f"wheel_{w}"].set_transform(_pose(px, py, 0.0, WHEEL_R))
        trace = np.vstack([d["x_m"], d["y_m"], np.full(len(d["x_m"]), 0.004)])
        vis[f"traces/{name}"].set_object(
            g.Line(g.PointsGeometry(trace.astype(np.float32)), g.LineBasicMaterial(color=colour))
        )
    anim = Animation(default_framerate=10)
    n = max((len(d["t_s"]) for d in runs.values()), default=0)
    for k in range(n):
        with anim.at_frame(vis, k) as frame:
            for name, d in runs.items():
                j = min(k, len(d["t_s"]) - 1)  # a car that stopped stays where it stopped
                pose = _pose(d["x_m"][j], d["y_m"][j], d["psi_rad"][j])
                frame[f"cars/{name}"].set_transform(pose)
                dl, dr = ackermann(float(d["delta_rad"][j]), WHEELBASE, TRACK)
                frame[f"cars/{name}/wheel_fl"].set_transform(
                    _pose(WHEELBASE, TRACK / 2, dl, WHEEL_R))
                frame[f"cars/{name}/wheel_fr"].set_transform(
                    _pose(WHEELBASE, -TRACK / 2, dr, WHEEL_R))
    root.set_animation(anim, play=False)


def write_html(out: Path, reference_xy: np.ndarray, runs: dict[str, dict[str, np.ndarray]]) -> Path:
    """A standalone HTML replay (no server, no network needed to open it)."""
    with visualizer() as vis:
        build_scene(vis, reference_xy, runs)
        html = vis.static_html()
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    tmp.write_text(html, encoding="utf-8")
    tmp.replace(out)
    return out


def load_run(run_dir: Path) -> tuple[np.ndarray, dict[str, dict[str, np.ndarray]]]:
    """The reference path and every controller's log from a result folder."""
    import json

    from testbed.csvio import InputError, numeric_columns, read_rows

    summary_path = run_dir / "summary.json"
    if not summary_path.is_file():
        raise InputError(f"{run_dir}: not a result folder (no summary.json)")
    try:
        summary = json.loads(summary_path.read_text())
    except ValueError as exc:
        raise InputError(f"{summary_path}: not valid JSON ({exc})") from None
    ref_path = run_dir / "reference.csv"
    header, rows = read_rows(ref_path)
    cols, _ = numeric_columns(ref_path, header, rows, ("x_m", "y_m"))
    ref = np.column_stack([cols["x_m"], cols["y_m"]])
    runs = {}
    for name in summary.get("controllers", {}):
        p = run_dir / f"{name}.csv"
        header, rows = read_rows(p)
        if rows:
            cols, _ = numeric_columns(p, header, rows, ("t_s", "x_m", "y_m", "psi_rad",
                                                       "delta_rad"))
            runs[name] = cols
    return ref, runs
