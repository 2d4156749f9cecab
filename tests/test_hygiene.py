"""The suite itself: no test depends on wall-clock speed.

A test that counted OSQP's iterations kept OSQP's 50 ms wall-clock cap and failed 3 times out of
3 beside three CPU-bound processes. These checks read the tests' source: a timeout may only be
the hang guard (tests.conftest.HANG_GUARD_S, far above any run), no assertion may read a
clock, and hypothesis runs without deadlines.
"""

from __future__ import annotations

import ast
from pathlib import Path

import hypothesis

TESTS = sorted(Path(__file__).resolve().parent.glob("*.py"))
CLOCKS = {"perf_counter", "perf_counter_ns", "monotonic", "time", "time_ns", "process_time"}


def _trees():
    for p in TESTS:
        yield p, ast.parse(p.read_text(), filename=str(p))


def test_timeouts_are_only_the_hang_guard():
    bad = []
    for p, tree in _trees():
        for node in ast.walk(tree):
            if isinstance(node, ast.Call):
                for kw in node.keywords:
                    if kw.arg in ("timeout", "time_limit", "time_limit_s", "deadline"):
                        ok = ((isinstance(kw.value, ast.Name) and kw.value.id == "HANG_GUARD_S")
                              or (isinstance(kw.value, ast.Constant) and kw.value.value is None))
                        if not ok:
                            bad.append(f"{p.name}:{node.lineno} {kw.arg}=")
    assert not bad, bad


def test_no_assertion_reads_a_clock():
    bad = []
    for p, tree in _trees():
        for node in ast.walk(tree):
            if isinstance(node, ast.Assert):
                for sub in ast.walk(node):
                    if isinstance(sub, ast.Attribute) and sub.attr in CLOCKS:
                        bad.append(f"{p.name}:{node.lineno}")
    assert not bad, bad


def test_hypothesis_has_no_deadline():
    assert hypothesis.settings.default.deadline is None


# The car's identified figures (mpc.vehicle: VehicleParams and ActuatorModel), each typed once.
# A number token equal to one of them elsewhere in the code is a second source that can drift
# (strings and comments may quote them).
VEHICLE_FIGURES = {"0.174", "0.0691", "0.1049", "0.087", "0.03182", "0.184", "0.065", "0.134",
                   "0.19", "49.06", "1.744"}


def test_the_cars_figures_are_typed_once():
    import tokenize

    repo = Path(__file__).resolve().parents[1]
    bad = []
    for folder in ("mpc", "testbed", "scripts"):
        for p in sorted((repo / folder).rglob("*.py")):
            if p == repo / "mpc" / "vehicle.py":
                continue
            with open(p, "rb") as f:
                for tok in tokenize.tokenize(f.readline):
                    if tok.type == tokenize.NUMBER and tok.string in VEHICLE_FIGURES:
                        bad.append(f"{p.relative_to(repo)}:{tok.start[0]} {tok.string}")
    assert not bad, bad
    # and the one source is what the parameters and the replay use
    from mpc.params import PRESETS
    from mpc.vehicle import SAV
    from testbed.figures.replay import GEOMETRY

    assert all(p.wheelbase_m == SAV.wheelbase_m for p in PRESETS.values())
    assert GEOMETRY["wheelbase_m"] == SAV.wheelbase_m


def _packages() -> tuple[str, ...]:
    """Every package of the project, found on disk (a new wing cannot escape the checks)."""
    repo = Path(__file__).resolve().parents[1]
    found = [".".join(init.parent.relative_to(repo).parts)
             for top in ("mpc", "testbed") for init in (repo / top).rglob("__init__.py")]
    return tuple(sorted(found))


PACKAGES = _packages()


def _modules(package: str) -> list[str]:
    repo = Path(__file__).resolve().parents[1]
    folder = repo.joinpath(*package.split("."))
    names = [f"{package}.{p.stem}" for p in folder.glob("*.py") if p.stem != "__init__"]
    names += [f"{package}.{p.name}" for p in folder.iterdir()
              if (p / "__init__.py").is_file()]
    return sorted(names)


def test_pyproject_installs_every_package():
    """A wing missing from pyproject's list would be left out of a wheel and of CI's install."""
    import tomllib

    repo = Path(__file__).resolve().parents[1]
    listed = tomllib.loads((repo / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    assert sorted(set(listed) - {"testbed.mjcf"}) == sorted(PACKAGES)


# The floors of each package: an import goes to a lower floor or stays within its own wing
# (the order mpc/__init__.py and testbed/__init__.py state). A wing is a subpackage or a
# top-level module named here; every other top-level module is its package's ground floor.
FLOORS = {
    "mpc": 0, "mpc.reference": 1, "mpc.frenet": 2, "mpc.qp": 3, "mpc.lpv": 4, "mpc.nmpc": 4,
    "mpc.compensation": 4, "mpc.baselines": 4,
    "testbed.kernels": 0, "testbed": 1, "testbed.output": 2, "testbed.plant": 3,
    "testbed.references": 3, "testbed.perturb": 3, "testbed.grip": 4,
    "testbed.terminal_cache": 3, "testbed.isolation": 3, "testbed.controllers": 4,
    "testbed.runner": 5,
    "testbed.params_file": 5,
    "testbed.figures": 6, "testbed.results": 7, "testbed.experiment": 8,
    "testbed.regression": 9, "testbed.gym_env": 9, "testbed.best_start": 9, "testbed.check": 9,
    "testbed.sweep": 10,
    "testbed.cli": 11,
}


def _floor(module: str) -> tuple[int, str]:
    """(floor, wing) of a module: its wing is the longest name in FLOORS it is in."""
    for wing in sorted(FLOORS, key=len, reverse=True):
        if module == wing or module.startswith(wing + "."):
            return FLOORS[wing], wing
    raise AssertionError(f"{module} is in no package of FLOORS")


def test_each_package_docstring_lists_every_module():
    import importlib

    for package in PACKAGES:
        doc = importlib.import_module(package).__doc__ or ""
        missing = [m for m in _modules(package) if f"`{m.rsplit('.', 1)[-1]}`" not in doc
                   and f":mod:`{m}`" not in doc]
        assert not missing, f"{package}'s docstring does not list {missing}"


def test_mpc_imports_with_mujoco_and_matplotlib_blocked():
    """mpc is pure numerics: every module imports in a fresh interpreter where mujoco,
    matplotlib, numba and testbed cannot be imported at all (the compilation is testbed's)."""
    import subprocess
    import sys

    from tests.conftest import HANG_GUARD_S

    code = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ('mujoco', 'matplotlib', 'testbed', 'numba'):\n"
        "            raise ImportError(f'{name} is blocked')\n"
        "sys.meta_path.insert(0, Block())\n"
        "import importlib\n"
        f"for m in {[m for p in PACKAGES if p.startswith('mpc') for m in _modules(p)]!r}:\n"
        "    importlib.import_module(m)\n"
        "print('ok')\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=HANG_GUARD_S)
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr[-2000:]


def test_no_import_runs_back_up_and_none_loops():
    """The layers: mpc imports nothing of testbed or scripts, testbed nothing of scripts;
    and the imports within the project form no cycle: those at module level, inside
    functions and for type checking alike (a cycle through a function-local import is still
    two modules that need each other)."""
    repo = Path(__file__).resolve().parents[1]
    graph: dict[str, set[str]] = {}
    known = {m for package in PACKAGES for m in _modules(package)}
    for package in PACKAGES:
        for m in _modules(package):
            path = repo.joinpath(*m.split("."))
            path = path / "__init__.py" if path.is_dir() else path.with_suffix(".py")
            deps = set()
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                    # "from mpc.lpv import qp_build" names the module mpc.lpv.qp_build
                    subs = {f"{node.module}.{a.name}" for a in node.names} & known
                    deps.update(subs or {node.module})
                elif isinstance(node, ast.Import):
                    deps.update(a.name for a in node.names)
            graph[m] = {d for d in deps if d.split(".")[0] in ("mpc", "testbed", "scripts")}
    for m, deps in graph.items():
        if m.startswith("mpc."):
            assert all(d.startswith("mpc") for d in deps), (m, deps)
        assert not any(d.startswith("scripts") for d in deps), (m, deps)
        floor, wing = _floor(m)
        same = [d for d in deps if d.split(".")[0] == m.split(".")[0]]  # mpc is below testbed
        up = [d for d in same if _floor(d)[1] != wing and _floor(d)[0] >= floor]
        assert not up, f"{m} (floor {floor}) imports {up} on its floor or above"
    # A package's __init__ may re-export its modules; a cycle through it is still a cycle.
    state: dict[str, int] = {}

    def visit(m: str, trail: list[str]) -> None:
        state[m] = 1
        for d in graph.get(m, ()):
            if state.get(d) == 1:
                raise AssertionError("import cycle: " + " -> ".join([*trail, m, d]))
            if d in graph and not state.get(d):
                visit(d, [*trail, m])
        state[m] = 2

    for m in graph:
        if not state.get(m):
            visit(m, [])
