"""The compiled kernels' machinery, apart from the maths that declares them (mpc.kernels):

- ``loader``: binds a kernel library to the extension module built ahead of time (found by a
  key of its sources, numpy, Python and the CPU, checked by its SHA-256, built where missing
  under a file lock, said while it builds), or to numba's JIT, as ``$LPV_TESTBED_KERNELS``
  says; ``testbed build-kernels`` runs it up front;
- ``build``: the one module that imports numba: JIT dispatchers, and the ahead-of-time build
  that the loader runs in a subprocess.

Importing :mod:`testbed` installs the loader as mpc's binder (:func:`loader.install`).
"""
