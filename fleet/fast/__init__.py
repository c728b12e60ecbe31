"""The fast in-process engine: the same run as :func:`fleet.sim.run_sim`, across agents.

See :mod:`fleet.fast.engine` (the driver), :mod:`fleet.fast.kernel` (the loops, compiled by
numba when the ``fast`` extra is installed) and :mod:`fleet.fast.vector` (numpy, always there).
"""
