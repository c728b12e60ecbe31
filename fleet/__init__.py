"""fleet: an emulator of networked robot fleets.

The math lives in :mod:`agent.lbf` (the controller) and :mod:`world.kinematics`;
:mod:`fleet.core.config` validates scenarios, :mod:`fleet.sim` runs one in-process and
:mod:`fleet.core.record` writes and reads the MCAP record. Only :mod:`fleet.core.transport`,
:mod:`fleet.supervisor`, :mod:`fleet.launcher`, :mod:`agent.node` and
:mod:`world.node` import Zenoh; only :mod:`fleet.core.wire` knows the wire format.
"""

__version__ = "0.1.0"
