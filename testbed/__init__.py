"""The testbed: controllers in lockstep on identical MuJoCo plants, and the `testbed` command line.

The ground floor, one line each:

- :mod:`testbed.experiment`: one record of a run, and the function that runs it.
- :mod:`testbed.results`: the result folder's summary, logs, figures and replay.
- :mod:`testbed.runner`: the lockstep loop, its log rows and statuses.
- :mod:`testbed.controllers`: controller names and how each is built (with compensation).
- :mod:`testbed.isolation`: a plug-in controller in a process of its own (``--isolate-plugins``).
- :mod:`testbed.terminal_cache`: terminal certificates shipped and cached on disk.
- :mod:`testbed.params_file`: parameter files (TOML), the fields a user may set and their checks.
- :mod:`testbed.perturb`: seeded faults and changes to the plant (``--perturb``).
- :mod:`testbed.grip`: the grip and the steering a reference asks of the perturbed plant, and
  the warnings.
- :mod:`testbed.best_start`: the best open-loop start a search finds on the plant, what any
  controller could do in a run's first seconds.
- :mod:`testbed.limits`: the bounds of an experiment's options, the one table of them.
- :mod:`testbed.plant_names`: the plant presets' names and descriptions, the one table of them.
- :mod:`testbed.smoothness`: how smooth the commands are.
- :mod:`testbed.stats`: the statistics every report uses.
- :mod:`testbed.argtypes`: argparse types with one-line errors (the command line, reference
  options).
- :mod:`testbed.signals`: how SIGINT, SIGTERM and SIGHUP stop a run or a campaign.
- :mod:`testbed.suggest`: "did you mean" for a misspelt option, scenario, controller or fault.
- :mod:`testbed.regression`: the tracking and smoothness baselines the tests hold.
- :mod:`testbed.check`: ``testbed.check_controller``, the plug-in interface's rules checked on
  a factory.
- :mod:`testbed.gym_env`: the Gymnasium environment ``testbed/SAVTracking-v0`` (the ``gym``
  extra).

The wings, each with its rooms listed in its own docstring:

- :mod:`testbed.plant`: the MuJoCo plant, its low level, tyres, validation and open loop.
- :mod:`testbed.references`: the built-in scenarios, circuits, reference files and options.
- :mod:`testbed.output`: result folders, their files, and what the console prints.
- :mod:`testbed.figures`: the figures and the meshcat replays.
- :mod:`testbed.cli`: the command line (``testbed run``, ``bench`` and the rest).
- :mod:`testbed.sweep`: campaigns (``testbed sweep``) on Dask, resumable.
- :mod:`testbed.kernels`: the compiled kernels' loader and build (numba, ahead of time).

Importing the package installs its kernel loader as mpc's binder (mpc.kernels.set_binder), so
that every kernel library the testbed uses runs compiled code.
"""

from testbed import signals as _signals

if _signals.started_as_command():  # a Ctrl-C while this package loads: one line, exit 1
    _signals.stop_while_loading()

from testbed.kernels import loader as _kernel_loader

_kernel_loader.install()


def version() -> str:
    """The installed project's version (the command line's --version, a campaign cell's hash)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as _installed

    try:
        return _installed("lpv-mpc-testbed")
    except PackageNotFoundError:  # run from a checkout that is not installed
        return "unknown (not installed)"


def check_controller(factory, *args, **kwargs) -> list[str]:
    """Check a plug-in controller's factory against the interface's rules
    (:func:`testbed.check.check_controller`: its arguments, what it checks, what it raises)."""
    from testbed.check import check_controller as check

    return check(factory, *args, **kwargs)
