"""The plant's compiled kernels as one library (:mod:`mpc.kernels`): the tyre forces, the low
level and the period loop, compiled ahead of time into one extension module."""

from mpc.kernels import KernelLibrary

PLANT_KERNELS = KernelLibrary(
    "plant",
    ("testbed.plant.tyres_compiled", "testbed.plant.lowlevel_compiled",
     "testbed.plant.period_compiled"),
    "testbed.plant.kernels:PLANT_KERNELS")

__all__ = ["PLANT_KERNELS"]
