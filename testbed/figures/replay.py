"""Replays of a run in meshcat's viewer: one standalone HTML file, or served live on loopback.

The page is meshcat's three.js viewer (its JavaScript inlined from the installed ``meshcat``
package) with the testbed's player on top (``replay_assets/replay.js``):
- a chase camera that follows a car (each car selectable) and an overview from above;
- a title and legend naming the run, the scenario, the plant and each car's controller and
  colour, and a readout of time and, per car, speed v (m/s), e_y (cm) and e_psi (rad);
- the reference as a line kept a few pixels wide at any distance, over the LPV MPC's soft
  error box as a band; each car's path so far; a disc above each car when seen from afar;
- translucent cars, each narrower and a little higher than the one before, so that cars on
  top of each other stay distinguishable;
- a red marker where a car was declared lost or failed, with the reason.

Building the page needs no server and no network: the run's logs are embedded as JSON and the
page opens from disk (``replay.html`` in every result folder). ``testbed replay DIR`` serves the
same page from an HTTP server bound to 127.0.0.1 only.
"""

from __future__ import annotations

import html
import http.server
import importlib.util
import json
import re
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mpc.vehicle import SAV
from testbed.output.csvio import InputError, numeric_columns, read_json, read_rows

ASSETS = Path(__file__).with_name("replay_assets")
# The cars' colours, the figures' too (testbed.figures.plots): matplotlib's tab10 reordered so
# that no two of the first six are alike (its red and brown were the 4th and 6th: lpv-osqp and
# pure pursuit in a six-controller run), and its grey, the reference's, last.
CAR_COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#17becf", "#bcbd22",
               "#e377c2", "#8c564b", "#7f7f7f"]
# The SAV's geometry in metres: the identified figures from mpc.vehicle; the body's, for
# drawing only, about the MJCF's chassis box (0.25 m by 0.09 m).
GEOMETRY = {"wheelbase_m": SAV.wheelbase_m, "track_m": SAV.track_m,
            "wheel_radius_m": SAV.wheel_radius_m, "wheel_width_m": 0.024,
            "body_length_m": 0.25, "body_width_m": 0.09, "body_height_m": 0.04,
            "body_z_m": 0.045}
Z_STEP_M = 0.006  # each car drawn this much higher than the one before it
WIDTH_STEP = 0.15  # and this much narrower
LOG_COLUMNS = ("t_s", "x_m", "y_m", "psi_rad", "delta_rad", "v_mps", "e_y_m", "e_psi_rad")
ENDED_BADLY = ("lost", "failed")
# Defaults for result folders written before summary.json carried these (testbed.runner,
# mpc.params): the lost-track bounds and the soft error box.
DEFAULT_BOUNDS = {"lost_e_y_m": 0.5, "lost_e_psi_rad": 1.0, "soft_e_y_m": 0.1,
                  "soft_e_psi_rad": 0.5, "soft_v_mps": 0.1}


class ReplayError(RuntimeError):
    """The replay page cannot be built (meshcat's viewer is missing)."""


@dataclass
class Car:
    name: str
    description: str
    colour: str
    status: str
    error: str
    log: dict[str, np.ndarray]

    def event(self) -> dict | None:
        """Where and when the car was declared lost or failed (its last logged pose)."""
        if self.status not in ENDED_BADLY or len(self.log["t_s"]) == 0:
            return None
        return {"t_s": float(self.log["t_s"][-1]), "x_m": float(self.log["x_m"][-1]),
                "y_m": float(self.log["y_m"][-1])}


@dataclass
class Replay:
    """What a replay page shows: the reference, the cars, and the words around them."""

    title: str
    subtitle: str
    reference_xy: np.ndarray
    closed: bool
    bounds: dict[str, float]
    cars: list[Car] = field(default_factory=list)

    def legend(self) -> list[str]:
        b = self.bounds
        return [
            "black line: the reference; grey band: |e_y| <= "
            f"{b['soft_e_y_m']:.2f} m, the MPC's soft error box; a car is declared lost beyond "
            f"|e_y| {b['lost_e_y_m']:g} m or |e_psi| {b['lost_e_psi_rad']:g} rad",
            "behind each car its path so far, in its colour; seen from afar, a disc above it",
            f"cars are translucent, each {100 * WIDTH_STEP:.0f} % narrower and "
            f"{1000 * Z_STEP_M:.0f} mm higher than the one before, so overlapping cars stay "
            "distinguishable",
            "keys: space play/pause, c chase, o overview, 1-9 select a car, arrows -/+ 1 s; "
            "drag to orbit, scroll to zoom; meshcat's menu (top right) toggles objects",
        ]

    def payload(self) -> dict:
        def r(a, nd):
            return np.round(np.asarray(a, dtype=float), nd).tolist()

        cars = []
        for i, c in enumerate(self.cars):
            lg = c.log
            cars.append({
                "name": c.name, "description": c.description, "colour": c.colour,
                "status": c.status, "error": c.error, "event": c.event(),
                "z_offset_m": Z_STEP_M * i,
                "t": r(lg["t_s"], 3), "x": r(lg["x_m"], 4), "y": r(lg["y_m"], 4),
                "psi": r(lg["psi_rad"], 4), "delta": r(lg["delta_rad"], 4),
                "v": r(lg["v_mps"], 3), "e_y": r(lg["e_y_m"], 5),
                "e_psi": r(lg["e_psi_rad"], 4),
            })
        return {"title": self.title, "subtitle": self.subtitle, "closed": self.closed,
                "reference": {"x": r(self.reference_xy[:, 0], 4),
                              "y": r(self.reference_xy[:, 1], 4)},
                "bounds": self.bounds, "geometry": GEOMETRY, "legend": self.legend(),
                "cars": cars}


def meshcat_viewer_js() -> str:
    """The installed meshcat package's viewer bundle (three.js and meshcat's Viewer)."""
    spec = importlib.util.find_spec("meshcat")  # located, not imported (it pulls in zmq)
    if spec is None or spec.origin is None:
        raise ReplayError("the meshcat package is not installed (pip install meshcat)")
    js = Path(spec.origin).parent / "viewer" / "dist" / "main.min.js"
    if not js.is_file():
        raise ReplayError(f"meshcat's viewer bundle is missing: {js}")
    return js.read_text(encoding="utf-8")


def render_html(replay: Replay) -> str:
    """The standalone page: no server, no network needed to open it."""
    data = json.dumps(replay.payload(), separators=(",", ":"), allow_nan=False)
    data = data.replace("</", "<\\/")  # JSON inside <script> must not close it
    parts = {
        "TITLE": html.escape(replay.title),
        "CSS": (ASSETS / "replay.css").read_text(encoding="utf-8"),
        "MESHCAT_JS": meshcat_viewer_js(),
        "DATA": data,
        "REPLAY_JS": (ASSETS / "replay.js").read_text(encoding="utf-8"),
    }
    template = (ASSETS / "replay.html").read_text(encoding="utf-8")
    # One pass, so that nothing inserted is itself searched for placeholders.
    return re.sub(r"\{\{([A-Z_]+)\}\}", lambda m: parts[m.group(1)], template)


def write_html(out: Path, replay: Replay) -> Path:
    """Write the standalone replay atomically; returns its path."""
    from testbed.output.atomic import write_text

    return write_text(out, render_html(replay))


def _finite(v) -> bool:
    return isinstance(v, int | float) and np.isfinite(v)


def load_run(run_dir: Path) -> Replay:
    """The replay of a result folder (summary.json, reference.csv, one CSV per controller)."""
    summary_path = run_dir / "summary.json"
    if not run_dir.is_dir() or not summary_path.exists():
        raise InputError(f"{run_dir}: not a result folder (no summary.json)")
    summary = read_json(summary_path)
    if not isinstance(summary, dict) or not isinstance(summary.get("controllers"), dict):
        raise InputError(f"{summary_path}: not a run's summary (no 'controllers' object)")
    ref_path = run_dir / "reference.csv"
    header, rows = read_rows(ref_path)
    cols, _ = numeric_columns(ref_path, header, rows, ("x_m", "y_m"))
    ref = np.column_stack([cols["x_m"], cols["y_m"]])
    if len(ref) < 2:
        raise InputError(f"{ref_path}: fewer than two points")
    bounds = dict(DEFAULT_BOUNDS)
    given = summary.get("bounds")
    if isinstance(given, dict):
        bounds.update({k: float(v) for k, v in given.items() if k in bounds and _finite(v)})
    from testbed.output.outdir import controller_csv

    cars = []
    for i, (name, c) in enumerate(summary["controllers"].items()):
        c = c if isinstance(c, dict) else {}
        p = controller_csv(run_dir, name, summary_path)
        header, rows = read_rows(p)
        if rows:
            log, _ = numeric_columns(p, header, rows, LOG_COLUMNS)
        else:
            log = {k: np.zeros(0) for k in LOG_COLUMNS}
        cars.append(Car(name=name, description=str(c.get("description", name)),
                        colour=CAR_COLOURS[i % len(CAR_COLOURS)],
                        status=str(c.get("status", "unknown")), error=str(c.get("error", "")),
                        log=log))
    scenario = str(summary.get("scenario", run_dir.name))
    names = ", ".join(car.name for car in cars) or "no controllers"
    traj = summary.get("trajectory")
    traj = traj if isinstance(traj, dict) else {}
    bits = [f"run {run_dir.resolve().name}", f"{summary.get('plant', '?')} plant"]
    if summary.get("params"):
        bits.append(f"parameters {summary['params']}")
    if _finite(traj.get("length_m")) and _finite(traj.get("duration_s")):
        bits.append(f"reference {traj['length_m']:.1f} m, {traj['duration_s']:.1f} s")
    if isinstance(summary.get("perturb"), dict) and summary["perturb"]:
        bits.append("perturbed: " + ", ".join(f"{k}={v}" for k, v in summary["perturb"].items()))
    if summary.get("latency") not in (None, "none"):
        bits.append(f"latency {summary['latency']}")
    if isinstance(summary.get("perturb"), dict) and summary["perturb"]:
        bits.append(f"seed {summary.get('seed', 0)}")
    from testbed.output.console import beyond_plant

    bits += [f"beyond this plant's {k}" for k in beyond_plant(summary)]
    closed = bool(np.hypot(*(ref[-1] - ref[0])) < 1e-3)
    return Replay(title=f"{scenario}: {names} (testbed replay)", subtitle="; ".join(bits),
                  reference_xy=ref, closed=closed, bounds=bounds, cars=cars)


# --------------------------------------------------------------------------- live viewer
LOOPBACK = "127.0.0.1"


class _Handler(http.server.BaseHTTPRequestHandler):
    page: bytes = b""

    def do_GET(self) -> None:
        if self.path.split("?")[0] not in ("/", "/index.html", "/replay.html"):
            self.send_error(404)
            return
        self.send_response(200)
        self.send_header("Content-Type", "text/html; charset=utf-8")
        self.send_header("Content-Length", str(len(self.page)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(self.page)

    def log_message(self, format, *args) -> None:
        pass  # no request log on the console


def serve(page: str, port: int | None = None) -> http.server.ThreadingHTTPServer:
    """An HTTP server on 127.0.0.1 only, serving ``page`` at ``/``, in a daemon thread.

    ``port=None`` takes the first free port from 7000 (meshcat's usual one) to 7019, then any;
    ``port=0`` any free port. Call ``shutdown()`` and ``server_close()`` to stop it.
    """
    handler = type("ReplayHandler", (_Handler,), {"page": page.encode("utf-8")})
    candidates = [port] if port is not None else [*range(7000, 7020), 0]
    last: OSError | None = None
    for p in candidates:
        try:
            server = http.server.ThreadingHTTPServer((LOOPBACK, p), handler)
            break
        except OSError as exc:
            last = exc
    else:
        raise InputError(f"--port {port}: cannot listen on {LOOPBACK} ({last})")
    server.daemon_threads = True
    threading.Thread(target=server.serve_forever, name="replay-http", daemon=True).start()
    return server


__all__ = ["CAR_COLOURS", "Replay", "ReplayError", "load_run", "render_html", "serve",
           "write_html"]
