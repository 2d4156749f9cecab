"""The testbed: controllers in lockstep on identical MuJoCo plants, and the `testbed` command line.

Modules, one line each (the car's world is the :mod:`testbed.plant` subpackage):

- :mod:`testbed.plant`: the MuJoCo plant, its low level, tyres, validation and open loop.
- :mod:`testbed.plant_names`: the plant presets' names and descriptions, the one table of them.
- :mod:`testbed.limits`: the bounds of an experiment's options, the one table of them.
- :mod:`testbed.perturb`: seeded faults and changes to the plant (``--perturb``).
- :mod:`testbed.grip`: the grip a reference asks of the perturbed plant, and the warning.
- :mod:`testbed.scenarios`: the built-in scenarios.
- :mod:`testbed.circuits`: real circuit segments and other references no one here tuned for.
- :mod:`testbed.reference_file`: reading a reference file (``--trajectory``).
- :mod:`testbed.reference_options`: the options that shape a reference.
- :mod:`testbed.controllers`: controller names and how each is built (with compensation).
- :mod:`testbed.terminal_cache`: terminal certificates shipped and cached on disk.
- :mod:`testbed.experiment`: one record of a run, and the function that runs it.
- :mod:`testbed.runner`: the lockstep loop, its log rows and statuses.
- :mod:`testbed.smoothness`: how smooth the commands are.
- :mod:`testbed.stats`: the statistics every report uses.
- :mod:`testbed.results`: the result folder's summary, logs, figures and replay.
- :mod:`testbed.provenance`: what a result was made with (machine, versions, the pinned set).
- :mod:`testbed.outdir`: claiming a result folder before the run.
- :mod:`testbed.livelog`: the CSVs written as the run goes.
- :mod:`testbed.atomic`: every file written whole or not at all.
- :mod:`testbed.csvio`: reading CSV and JSON files, with errors naming the file and line.
- :mod:`testbed.plots`: the figures.
- :mod:`testbed.figure_workers`: a run's figures drawn by two helper processes started with it.
- :mod:`testbed.replay`: meshcat replays, standalone HTML or served on loopback.
- :mod:`testbed.screenshot`: headless Chromium screenshots of a replay.
- :mod:`testbed.report`: what the commands print (the run table, the progress bar).
- :mod:`testbed.bench`: ``testbed bench``, controllers timed on the same states.
- :mod:`testbed.regression`: the tracking and smoothness baselines the tests hold.
- :mod:`testbed.campaign`: a campaign file (TOML) and the cells it expands to.
- :mod:`testbed.sweep`: ``testbed sweep``, a campaign's cells run on Dask, resumable.
- :mod:`testbed.sweep_report`: a campaign's results.csv and report, from its records.
- :mod:`testbed.docblocks`: generated blocks in Markdown documents.
- :mod:`testbed.signals`: how SIGINT, SIGTERM and SIGHUP stop a run.
- :mod:`testbed.argtypes`: argparse types with one-line errors.
- :mod:`testbed.runcmd`: ``testbed run`` and its result folder.
- :mod:`testbed.cli`: the command line, the only reader of argv.
- :mod:`testbed.gym_env`: the Gymnasium environment ``testbed/SAVTracking-v0`` (the ``gym``
  extra).
- :mod:`testbed.entry`: the console script.
- :mod:`testbed.kernels`: the compiled kernels' loader and build (numba, ahead of time).

Importing the package installs its kernel loader as mpc's binder (mpc.kernels.set_binder), so
that every kernel library the testbed uses runs compiled code.
"""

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
