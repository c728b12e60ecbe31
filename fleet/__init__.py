"""fleet: an emulator of networked robot fleets.

The math lives in :mod:`agent.lbf` (the paper's law) and :mod:`world.kinematics`; the
foundation :mod:`fleet.core` is pure (:mod:`fleet.core.config` validates scenarios,
:mod:`fleet.core.wire` declares every message and key); :mod:`fleet.net` holds the Zenoh
sessions, the role processes' frame and security; :mod:`fleet.record` writes and reads the MCAP
record; :mod:`fleet.sim` runs a scenario in one process. Only :mod:`fleet.net`,
:mod:`fleet.supervisor`, :mod:`fleet.launcher`, :mod:`agent.node` and :mod:`world.node`
import Zenoh; only :mod:`fleet.core.wire` knows the wire format.
"""

__version__ = "0.1.0"
