"""The fast in-process engine: the same run as :func:`fleet.sim.run_sim`, across agents.

See :mod:`fleet.fast.engine` (the driver), :mod:`fleet.fast.arrays` (the scenario as the
kernels' structures of arrays), :mod:`fleet.fast.kernel` (the loops, compiled by numba when
the ``fast`` extra is installed), :mod:`fleet.fast.vector` (numpy, always there) and
:mod:`fleet.fast.mirrors` (the paper's law's implementations, side by side).
"""
