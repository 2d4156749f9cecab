"""What a result was made with: the machine, Python and the packages that compute it.

Every ``summary.json`` records :func:`environment`; every document a script writes names
:func:`made_on`; ``testbed run --from DIR`` says which versions differ from the ones the folder
was made with (:func:`version_changes`). The numbers of this repository (BENCHMARKS.md, the
README's tables, the regression baselines) are made with the exact versions of
``constraints.txt``, the pinned set; the scripts that write them refuse any other
(:func:`require_pinned`). A result depends on the versions: another numpy sums in another order,
another MuJoCo integrates a contact differently, and a run moves in its last digits or more.

A time depends on the machine's load too: :func:`machine_load` records the CPUs and the load
average where a run starts and ends, and :func:`load_note` says when it exceeded the CPUs.
"""

from __future__ import annotations

import functools
import os
import platform
import re
import subprocess
from importlib import metadata
from pathlib import Path

# The packages whose versions a result depends on: the numerics, the plant, the solvers, the
# kernels' compiler, and what draws the figures and the replay.
PACKAGES = ("numpy", "scipy", "mujoco", "casadi", "osqp", "clarabel", "daqp", "cvxpy", "numba",
            "meshcat", "matplotlib")
# The pinned set, at the repository's root (a checkout: the scripts run there).
CONSTRAINTS = Path(__file__).resolve().parents[2] / "constraints.txt"
PINNED_INSTALL = 'pip install -e ".[dev]" -c constraints.txt'


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _git_commit() -> str:
    try:
        r = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                           timeout=5, cwd=Path(__file__).resolve().parent)
        return r.stdout.strip() if r.returncode == 0 else ""
    except (OSError, subprocess.SubprocessError):
        return ""


def _installed(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


@functools.cache
def _static_environment() -> tuple:
    """What does not change within a process (read once: the package metadata and git cost
    tens of milliseconds, and a run writes its summary twice)."""
    return tuple((p, _installed(p)) for p in PACKAGES), _cpu(), _git_commit()


def versions() -> dict[str, str | None]:
    """The installed version of each of :data:`PACKAGES` (None: not installed)."""
    return dict(_static_environment()[0])


def environment() -> dict:
    """summary.json's ``environment``: Python, the packages, the CPU and its cores, the git
    commit, and how the compiled kernels ran (docs/native.md: "native", or "jit" with the
    reason)."""
    packages, cpu, commit = _static_environment()
    from mpc.kernels import status

    kernels = {name: k["mode"] if not k["fallback"] else f"{k['mode']} ({k['fallback']})"
               for name, k in status().items() if k["mode"] is not None}
    return {"python": platform.python_version(), "packages": dict(packages), "cpu": cpu,
            "cores": os.cpu_count(), "git_commit": commit, "kernels": kernels}


def made_on(env: dict | None = None, load: bool = True) -> str:
    """One line naming the machine and versions (of ``env``, an :func:`environment`; by
    default this process's): 'Intel(R) Xeon(R) Processor (2 cores), Python 3.11.7, numpy
    2.4.6, ...'. Every document a script writes says it. For this process (``env`` None) it
    ends with the machine's load average (1 min) now, as the script writes its results, and
    the CPUs (``load`` False leaves it out, for a script that states its own)."""
    now = env is None
    env = environment() if env is None else env
    named = ", ".join(f"{k} {v}" for k, v in env.get("packages", {}).items() if v)
    line = f"{env.get('cpu', '?')} ({env.get('cores', '?')} cores), Python " \
           f"{env.get('python', '?')}, {named}"
    if now and load:
        m = machine_load()
        line += f", at a load average (1 min) of {m['start'][0]:.2f} on {m['cpus']} CPUs"
    return line


def version_changes(recorded: dict) -> list[str]:
    """What differs between the ``environment`` a result recorded and this process's: one
    'mujoco 4.1.0 -> 4.2.0' per package (and Python); empty when they agree. A package the
    record does not name is not compared."""
    now = versions()
    out = []
    if not isinstance(recorded, dict):  # a hand-edited summary: nothing to compare
        return out
    then_python = recorded.get("python")
    if isinstance(then_python, str) and then_python != platform.python_version():
        out.append(f"Python {then_python} -> {platform.python_version()}")
    packages = recorded.get("packages")
    for name, then in (packages.items() if isinstance(packages, dict) else ()):
        if name in now and (then is None or isinstance(then, str)) and then != now[name]:
            out.append(f"{name} {then or 'absent'} -> {now[name] or 'absent'}")
    return out


_PIN = re.compile(r"^\s*([A-Za-z0-9][A-Za-z0-9._-]*)\s*==\s*([^\s;#]+)")


def _normal(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()  # PEP 503


def pinned(path: Path = CONSTRAINTS) -> dict[str, str]:
    """The ``name==version`` lines of a constraints file, by normalised name; a line of
    another form is a ValueError naming the file and line."""
    out = {}
    for number, line in enumerate(path.read_text().splitlines(), 1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        m = _PIN.match(text)
        if m is None:
            raise ValueError(f"{path}:{number}: not a 'name==version' pin: {line.strip()!r}")
        out[_normal(m.group(1))] = m.group(2)
    return out


def unpinned(path: Path = CONSTRAINTS) -> list[str]:
    """Every pin of ``path`` this environment does not hold: 'mujoco 4.2.0 (pinned 4.1.0)'."""
    out = []
    for name, want in pinned(path).items():
        have = _installed(name)
        if have != want:
            out.append(f"{name} {have or 'not installed'} (pinned {want})")
    return out


def require_pinned(what: str, path: Path = CONSTRAINTS) -> None:
    """Refuse (exit 2, one line) to write the repository's tracked numbers ``what`` with
    other versions than the pinned set's: they would no longer be what constraints.txt says
    they were made with."""
    if not path.is_file():
        _refuse(f"{what}: the pinned set {path} is missing (run from a checkout)")
    wrong = unpinned(path)
    if wrong:
        more = f" and {len(wrong) - 3} more" if len(wrong) > 3 else ""
        _refuse(f"{what}: the tracked numbers are made with the pinned versions ({path.name}), "
                f"and this environment differs: {'; '.join(wrong[:3])}{more}. Install them in "
                f"a fresh virtual environment with `{PINNED_INSTALL}`")


def _refuse(message: str) -> None:
    import sys

    print(message, file=sys.stderr)
    raise SystemExit(2)


__all__ = ["CONSTRAINTS", "PACKAGES", "environment", "made_on", "pinned", "require_pinned",
           "unpinned", "version_changes", "versions"]


# ---------------------------------------------------------------------- the machine's load
def machine_load(start: dict | None = None) -> dict:
    """The machine's load where a run starts (``start`` None) or ends (the start's record
    given): the CPUs this process may use and the load average over 1, 5 and 15 minutes
    (``os.getloadavg``). A load above the CPUs means that processes wait for a core: wall
    times, deadline misses and ``--latency measured`` then depend on it, CPU times hardly."""
    now = [float(x) for x in os.getloadavg()]
    if start is None:
        return {"cpus": usable_cpus(), "start": now, "end": None}
    return {**start, "end": now}


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity where the system says, else all)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def load_note(load: dict) -> str | None:
    """One line when the 1-minute load average exceeded the CPUs at the start or the end of
    a run, else None."""
    worst = max(x[0] for x in (load.get("start"), load.get("end")) if x)
    if worst <= load["cpus"]:
        return None
    return (f"the machine's load average ({worst:.1f}) exceeded its {load['cpus']} CPUs: wall "
            f"times, deadline misses and --latency measured depend on it; the CPU times "
            f"(step_cpu_ms) hardly")
