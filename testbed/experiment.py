"""One record of what a run is made of, and the one function that runs it.

An :class:`Experiment` is plain data (it round-trips through JSON): the reference (a built-in
scenario, or a trajectory file with its options), the controllers by name with their parameter
set, the plant preset, the compensation, the perturbations, the latency, the duration and the
seed. :func:`prepare` turns it into a :class:`Setup` (the reference, the controllers, the run's
configuration, the plants' factory), checking on the way that the controllers' period is the
plant's; :func:`run_experiment` runs it. `testbed run`, `testbed bench`, the regression tests
and the scripts all compose their runs here: none builds one by hand.

The result folder of `testbed run` records the Experiment in ``summary.json``
(``"experiment"``), and ``testbed run --from DIR`` repeats it.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

from testbed.output.csvio import InputError
from testbed.references.options import FILE_OPTIONS

if TYPE_CHECKING:
    from mpc.params import MPCParams
    from mpc.reference.trajectory import Trajectory
    from testbed.runner import ControllerRun, RunConfig

# The options that shape a trajectory file, with their defaults: the command line's own.
REFERENCE_OPTIONS = FILE_OPTIONS
FILE_BOUNDS = (0.5, 1.0)  # lost-track bounds (m, rad) of a reference file (the scenarios' own)


@dataclass(frozen=True)
class Experiment:
    """What a run is made of (module docstring). ``scenario`` or ``trajectory`` names the
    reference; ``reference_options`` are the file's (REFERENCE_OPTIONS keys);
    ``params_changes`` and ``compensation_changes`` change the named parameter set and the
    plant's compensation (a scan's weights or delay); ``perturb`` holds testbed.perturb's
    fields; ``duration_s`` None is the reference's duration with slack."""

    scenario: str | None = "paper"
    trajectory: str | None = None
    reference_options: dict[str, Any] = field(default_factory=dict)
    controllers: tuple[str, ...] = ("lpv", "nmpc")
    params: str = "tuned"
    params_changes: dict[str, Any] = field(default_factory=dict)
    nmpc_changes: dict[str, Any] = field(default_factory=dict)
    plant: str = "sav"
    compensation: bool = True
    compensation_changes: dict[str, Any] = field(default_factory=dict)
    compensate_plugins: bool = False  # plug-in controllers inside the compensation too
    perturb: dict[str, Any] = field(default_factory=dict)
    latency: str | float = "none"
    duration_s: float | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "controllers", tuple(self.controllers))
        # JSON has no tuples: parameter vectors (q, r, e_max...) come back as lists.
        for name in ("params_changes", "nmpc_changes"):
            object.__setattr__(self, name, {
                k: tuple(v) if isinstance(v, list) else v
                for k, v in getattr(self, name).items()})
        if self.trajectory is not None:
            object.__setattr__(self, "scenario", None)
        unknown = set(self.reference_options) - set(REFERENCE_OPTIONS)
        if unknown:
            raise InputError(f"experiment: unknown reference option(s) {sorted(unknown)}")

    # ------------------------------------------------------------------ the checks
    def problems(self) -> list[tuple[str, str]]:
        """Every field that cannot be run as given, as (field, why): the kinds, the bounds
        of testbed.limits and testbed.perturb.LIMITS, and the names of the scenario, plant,
        parameter set, parameters and compensation settings. The command line's option types
        and the campaign loader read the same tables, so they refuse the same values."""
        from dataclasses import fields as dc_fields

        from mpc.params import PRESETS, MPCParams
        from testbed.limits import DURATION_S, SEED, latency_problem
        from testbed.perturb import fault_problem
        from testbed.plant_names import PLANT_PRESETS
        from testbed.references.options import reference_option_problem
        from testbed.references.scenarios import SCENARIOS

        out: list[tuple[str, str]] = []
        if self.trajectory is None:
            if self.scenario not in SCENARIOS:
                out.append(("scenario", f"unknown scenario {self.scenario!r}; choose from "
                                        f"{', '.join(SCENARIOS)}"))
            if self.reference_options:
                out.append(("reference_options", "a built-in scenario takes none"))
        elif not isinstance(self.trajectory, str):
            out.append(("trajectory", f"{self.trajectory!r} is not a file name"))
        for k, v in self.reference_options.items():
            why = reference_option_problem(k, v)
            if why:
                out.append((f"reference_options.{k}", why))
        if not self.controllers or not all(isinstance(c, str) and c for c in self.controllers):
            out.append(("controllers", f"{list(self.controllers)!r} is not a list of names"))
        if self.params not in PRESETS:
            out.append(("params", f"unknown parameter set {self.params!r}; choose from "
                                  f"{', '.join(PRESETS)}"))
        from testbed.params_file import FIELDS, field_problem

        names = {f.name for f in dc_fields(MPCParams)}
        for k, v in self.params_changes.items():
            # A parameter file's fields are checked as the file's are; the others (the period,
            # the scaling) only by name: diagnostics change them, never a file.
            why = field_problem(k, v) if k in FIELDS else (
                None if k in names else "unknown parameter")
            if why:
                out.append((f"params_changes.{k}", why))
        for k, v in self.nmpc_changes.items():
            why = field_problem(k, v, nmpc=True)
            if why:
                out.append((f"nmpc_changes.{k}", why))
        if self.plant not in PLANT_PRESETS:
            out.append(("plant", f"unknown plant {self.plant!r}; choose from "
                                 f"{', '.join(PLANT_PRESETS)}"))
        for name in ("compensation", "compensate_plugins"):
            if not isinstance(getattr(self, name), bool):
                out.append((name, f"{getattr(self, name)!r} is not true or false"))
        settings = _compensation_settings()
        for k, v in self.compensation_changes.items():
            why = ("unknown compensation setting" if k not in settings
                   else compensation_problem(k, v))
            if why:
                out.append((f"compensation_changes.{k}", why))
        from mpc.compensation.compensator import known_from_start_problem

        why = known_from_start_problem(self.compensation_changes.get("tyres_known"),
                                       self.compensation_changes.get("tyres_known_from_start"))
        if why:
            out.append(("compensation_changes.tyres_known_from_start", why))
        if (self.compensation_changes.get("delay_known_s") is not None
                and self.compensation_changes.get("estimate_delay") is False):
            out.append(("compensation_changes.delay_known_s", "needs estimate_delay: the "
                        "oracle takes the estimate's place"))
        for k, v in self.perturb.items():
            why = fault_problem(k, v)
            if why:
                out.append((f"perturb.{k}", why))
        checks = (("latency", latency_problem(self.latency)),
                  ("duration_s", None if self.duration_s is None
                   else DURATION_S.problem(self.duration_s)),
                  ("seed", SEED.problem(self.seed)))
        out += [(name, why) for name, why in checks if why]
        return out

    def check(self, where: str = "experiment") -> Experiment:
        """The experiment itself, or an InputError naming ``where``, the first field that
        cannot be run as given and why (:meth:`problems`)."""
        bad = self.problems()
        if bad:
            name, why = bad[0]
            raise InputError(f"{where}: {name}: {why}")
        return self

    # ------------------------------------------------------------------ plain data
    def to_dict(self) -> dict:
        """Plain data (a copy: dicts and sequences rebuilt, scalars shared), as
        ``dataclasses.asdict`` gives it, at a tenth of its cost (a campaign makes 10,000)."""
        d = {name: _plain(getattr(self, name)) for name in _FIELD_NAMES}
        d["controllers"] = list(self.controllers)
        return d

    @classmethod
    def from_dict(cls, d: object, where: str = "experiment") -> Experiment:
        if not isinstance(d, dict):
            raise InputError(f"{where}: not an experiment (a JSON object is needed)")
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise InputError(f"{where}: unknown field(s) {', '.join(unknown)}")
        try:
            exp = cls(**d)
        except (TypeError, AttributeError) as exc:  # a field of the wrong shape
            raise InputError(f"{where}: {exc}") from None
        return exp.check(where)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1, sort_keys=True)

    @classmethod
    def from_json(cls, text: str, where: str = "experiment") -> Experiment:
        try:
            return cls.from_dict(json.loads(text), where)
        except ValueError as exc:
            raise InputError(f"{where}: not valid JSON ({exc})") from None

    def with_(self, **changes) -> Experiment:
        return Experiment(**{**self.to_dict(), **changes})


_FIELD_NAMES = tuple(f.name for f in fields(Experiment))


def _plain(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return type(v)(_plain(x) for x in v)
    return v


@dataclass
class Setup:
    """An experiment made concrete: what the runner needs, and what the summary records."""

    experiment: Experiment
    trajectory: Trajectory
    name: str  # the scenario's name, or the file's stem
    source: str
    params: MPCParams
    controllers: dict
    config: RunConfig
    plant_factory: Callable
    physics_timestep_s: float
    control_period_s: float
    grip: dict = field(default_factory=dict)  # testbed.grip.grip_demand of the plant
    steering: dict = field(default_factory=dict)  # testbed.grip.steering_demand of the plant
    # The plant's steady turn the run starts in (testbed.plant.steady_turn), None on a straight.
    start: dict | None = None
    nmpc_params: MPCParams | None = None  # the NMPC's and its RTI's (None: ``params``)
    isolate_plugins: bool = False  # plug-ins built in processes of their own (prepare)
    # The machine's load at the start and end of the last runner's run
    # (testbed.output.provenance.machine_load; that runner updates it in place), for the summary.
    load: dict | None = None

    def runner(self):
        from testbed.runner import Runner

        runner = Runner(self.trajectory, self.controllers, self.plant_factory, self.config)
        self.load = runner.load
        return runner

    def summary(self, runs: dict[str, ControllerRun], wall_s: float) -> dict:
        """The contract's summary.json of these runs (docs/contract.md)."""
        from testbed.controllers import describe
        from testbed.perturb import Perturbation
        from testbed.results import build_summary

        exp = self.experiment
        s = build_summary(self.name, self.trajectory, self.source, runs, self.config, exp.plant,
                          self.physics_timestep_s, self.control_period_s, wall_s, exp.seed,
                          soft_error_box=self.params.e_max[:3], load=self.load)
        from mpc.compensation.compensator import DelayUndersteerCompensator
        from testbed.controllers import CONTROLLERS

        for n, c in s["controllers"].items():
            c["description"] = describe(n)
            c["compensated"] = isinstance(self.controllers.get(n), DelayUndersteerCompensator)
            if n not in CONTROLLERS:  # a plug-in: in a process of its own or in the run's
                c["isolated"] = self.isolate_plugins
        s["params"] = self.params.name
        s["parameters"] = {"mpc": parameters_record(self.params),
                           "nmpc": parameters_record(self.nmpc_params or self.params)}
        s["perturb"] = Perturbation(**exp.perturb).changes()
        s["compensation"] = exp.plant if exp.compensation else None
        s["grip"] = self.grip
        s["steering"] = self.steering
        s["start"] = self.start
        s["experiment"] = exp.to_dict()
        return s


def command_line(exp: Experiment) -> str:
    """The `testbed run` command that runs ``exp`` alone (parameter and compensation changes,
    which the command line has no options for, are said in a trailing comment)."""
    import shlex

    argv = ["testbed", "run"]
    if exp.trajectory is not None:
        argv += ["--trajectory", exp.trajectory]
        for k, v in exp.reference_options.items():
            opt = "--" + k.replace("_", "-")
            if isinstance(v, bool):
                argv += [opt] if v else []
            else:
                argv += [opt, f"{v:g}" if isinstance(v, float) else str(v)]
    else:
        argv += ["--scenario", exp.scenario or "paper"]
    argv += ["--controllers", ",".join(exp.controllers), "--plant", exp.plant,
             "--params", exp.params]
    if not exp.compensation:
        argv.append("--no-compensation")
    if exp.compensate_plugins:
        argv.append("--compensate-plugins")
    if exp.perturb:
        argv += ["--perturb", ",".join(f"{k}={v:.12g}" if isinstance(v, float) else f"{k}={v}"
                                       for k, v in exp.perturb.items())]
    if exp.latency != "none":
        argv += ["--latency", exp.latency if isinstance(exp.latency, str)
                 else f"{exp.latency:g}"]
    if exp.duration_s is not None:
        argv += ["--duration", f"{exp.duration_s:g}"]
    if exp.seed:
        argv += ["--seed", str(exp.seed)]
    text = shlex.join(argv)
    said = [f"{name} {value}" for name, value in (
        ("params_changes", exp.params_changes), ("nmpc_changes", exp.nmpc_changes),
        ("compensation_changes", exp.compensation_changes)) if value]
    if said:
        # A parameter file holds the first two (docs/tuning.md, section 10).
        text += "  # with " + ", ".join(said)
    return text


def _compensation_settings() -> set[str]:
    """The settings ``compensation_changes`` may change: the compensator's own parameters
    (the vehicle's model is the controllers' knowledge, not a setting)."""
    import inspect

    from mpc.compensation.compensator import DelayUndersteerCompensator

    sig = inspect.signature(DelayUndersteerCompensator.__init__)
    return set(sig.parameters) - {"self", "inner", "traj", "ts", "delta_max_rad", "w_max_radps",
                                  "vehicle"}


# A delay or time constant of the compensation beyond this is no actuator's (s).
COMPENSATION_TIME_MAX_S = 5.0


def compensation_problem(name: str, value: object) -> str | None:
    """Why ``value`` cannot be the compensation setting ``name`` (a known one), or None:
    the switches are true or false, the delays and time constants (s) in [0, 5] (the drive's
    delay may be null: no drive model; ``delay_known_s``, the delay's oracle, null for none),
    ``tyres_known`` two scales (front, rear) in the estimate's bounds."""
    import inspect

    from mpc.compensation.compensator import DelayUndersteerCompensator, tyres_known_problem

    default = inspect.signature(DelayUndersteerCompensator.__init__).parameters[name].default
    if isinstance(default, bool):
        return None if isinstance(value, bool) else f"{value!r} is not true or false"
    if name == "tyres_known":
        return None if value is None else tyres_known_problem(value)
    if value is None and name in ("drive_delay_s", "delay_known_s"):
        return None
    if not _number(value):
        return f"{value!r} is not a number (a time in s)"
    if not 0.0 <= value <= COMPENSATION_TIME_MAX_S:  # type: ignore[operator]
        return f"{value!r} is outside [0, {COMPENSATION_TIME_MAX_S:g}] (a time in s)"
    return None


def _number(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and v == v


def parameters_record(params: MPCParams) -> dict[str, Any]:
    """Every field of a parameter set, as summary.json records it (vectors as lists)."""
    return {f.name: list(v) if isinstance(v := getattr(params, f.name), tuple) else v
            for f in fields(params)}


def params_changes(params: MPCParams) -> dict[str, Any]:
    """How ``params`` differs from the preset it is named after (for an Experiment): the
    preset's name, or a changed set's (``tuned+horizon=20``: testbed.params_file)."""
    from mpc.params import PRESETS

    base = PRESETS[params.name.split("+", 1)[0]]
    return {f.name: getattr(params, f.name) for f in fields(params)
            if f.name != "name" and getattr(params, f.name) != getattr(base, f.name)}


def build_reference(exp: Experiment) -> tuple[Trajectory, str, str, tuple[float, float]]:
    """(trajectory, name, source label, lost bounds) of the experiment's reference; an
    InputError (one line, naming the file) for a reference the car cannot drive."""
    if exp.trajectory is not None:
        from testbed.references.from_file import load_reference

        o = {**REFERENCE_OPTIONS, **exp.reference_options}
        path = Path(exp.trajectory)
        loaded = load_reference(
            path, scale=o["scale"], speed_mps=o["speed"], laps=o["laps"],
            lower_speed=o["lower_speed"], smoothing_m=o["smoothing"],
            speed_profile=o["speed_profile"], rest=o["rest"], closed=o["closed"],
            safety=o["safety"])
        return loaded.trajectory, path.stem, str(path), FILE_BOUNDS
    from testbed.references.scenarios import scenario

    sc = scenario(exp.scenario or "paper")
    return sc.trajectory(), sc.name, sc.name, (sc.lost_e_y_m, sc.lost_e_psi_rad)


def prepare(exp: Experiment, reference: tuple | None = None, build: bool = True,
            isolate_plugins: bool = False) -> Setup:
    """Build everything the run needs; ``reference`` (build_reference's result) if already
    built; ``build=False`` leaves the controllers out (the Gymnasium environment's agent
    is the controller); ``isolate_plugins`` builds each plug-in in a process of its own
    (testbed.isolation: how the run runs, not what it is, so not an Experiment field). An
    InputError if the experiment cannot be run as given."""
    import numpy as np

    from mpc.params import PRESETS, InconsistentParametersError
    from testbed.controllers import build_controllers, parse_controllers
    from testbed.grip import grip_demand, steering_demand
    from testbed.limits import DURATION_S
    from testbed.params_file import build_params
    from testbed.perturb import Perturbation
    from testbed.plant import Plant
    from testbed.plant.steady_map import steady_map
    from testbed.runner import RunConfig, default_duration_s

    exp.check()
    traj, name, source, (lost_y, lost_psi) = reference or build_reference(exp)
    if exp.duration_s is None and default_duration_s(traj) > DURATION_S.hi:
        # A run as long as the reference (one at 1e-6 m/s, say): said before any work.
        raise InputError(f"{source}: the reference takes {traj.duration_s:.4g} s, longer than "
                         f"a run may last ({DURATION_S.hi:g} s); give --duration")
    names = parse_controllers(",".join(exp.controllers)) if build else []
    if exp.params not in PRESETS:
        raise InputError(f"experiment: unknown parameter set {exp.params!r}; choose from "
                         f"{', '.join(PRESETS)}")
    try:
        params, nmpc_params = build_params(exp.params, exp.params_changes, exp.nmpc_changes)
    except InputError as exc:
        raise InputError(f"experiment: params_changes: {exc}") from None
    pert = Perturbation(**exp.perturb)
    # Its limits and periods (a perturbation leaves them alone); the steering the reference
    # asks of the car as perturbed comes from that car's measured steady turns (about a
    # second of physics, once per car in a process: testbed.plant.steady_map).
    probe = Plant(exp.plant, perturbation=pert if pert.any else None)
    if abs(params.ts - probe.control_period_s) > 1e-12:
        raise InputError(f"experiment: the controllers' period {params.ts} s is not the "
                         f"plant's {probe.control_period_s} s")
    try:
        controllers = {} if not build else build_controllers(
            names, traj, params, plant=exp.plant if exp.compensation else None,
            solver_max_iter=pert.solver_max_iter, nmpc_params=nmpc_params,
            compensation=exp.compensation_changes or None,
            compensate_plugins=exp.compensate_plugins, isolate_plugins=isolate_plugins)
    except InconsistentParametersError as exc:
        raise InputError(f"{source}: {exc}") from None
    duration = exp.duration_s if exp.duration_s is not None else default_duration_s(traj)
    config = RunConfig(duration_s=duration, latency=exp.latency, lost_e_y_m=lost_y,
                       lost_e_psi_rad=lost_psi, a_max_mps2=probe.a_max_mps2,
                       w_max_radps=probe.w_delta_max_radps,
                       fixed_duration=exp.duration_s is not None, noise=pert.noise,
                       seed=exp.seed, offset_m=pert.offset_m)

    def make_plant():
        plant = Plant(exp.plant, seed=exp.seed, perturbation=pert if pert.any else None)
        if pert.patch != 1.0:  # the low-friction band at 40 % of the reference
            r = traj.sample(0.4 * traj.total_length_m)
            plant.set_patch(float(r.x_m), float(r.y_m), float(np.cos(r.psi_rad)),
                            float(np.sin(r.psi_rad)), 1.0, pert.patch)
        return plant

    # The car's own steady turn where the reference starts in a curve: found once per car in a
    # process (testbed.plant.Plant.steady_turn), the runner's plants start in it.
    v0, kappa0, _ = traj.speed_curvature(0.0)
    turn = probe.steady_turn(float(kappa0), float(v0))
    return Setup(experiment=exp, trajectory=traj, name=name, source=source, params=params,
                 nmpc_params=nmpc_params, isolate_plugins=isolate_plugins and build,
                 controllers=controllers, config=config, plant_factory=make_plant,
                 physics_timestep_s=probe.dt, control_period_s=probe.control_period_s,
                 grip=grip_demand(traj, probe.tyres.mu, pert.friction, pert.patch),
                 steering=steering_demand(traj, steady_map(exp.plant,
                                                           pert if pert.any else None),
                                          probe.servo.p.delta_max_rad, probe.control_period_s),
                 start=None if turn is None else turn.describe())


def run_experiment(exp: Experiment, progress: Callable[[int, int], None] | None = None
                   ) -> tuple[Setup, dict[str, ControllerRun]]:
    """Prepare and run ``exp``; the setup and each controller's run."""
    setup = prepare(exp)
    return setup, setup.runner().run(progress=progress)


__all__ = ["REFERENCE_OPTIONS", "Experiment", "Setup", "build_reference", "command_line",
           "params_changes",
           "prepare", "run_experiment"]
