"""The record's format: its version, its channels and the schema of each, shared by the
writer (:mod:`fleet.record.writer`) and the reader (:mod:`fleet.record.reader`).

Channels (``log_time`` is sim time in ns; every schema is a JSON schema, generated from the
message's one declaration in :mod:`fleet.core.wire`):

  /fleet/config   json     fleet.Config   once: the scenario, its TOML text, the array layout
  /fleet/step     msgpack  fleet.Step     every step: poses, commands ([u, omega, V, phi,
                                          status] per agent), heard, links up, c_ij, c_im, c_i0
  /fleet/events   json     fleet.Event    violations, link drops, goals reached, ...
  /fleet/summary  json     fleet.Summary  once, at the end
  /raw/<key>      msgpack  (none)         networked runs: every wire message, as received

and, for viewers, Foxglove's standard messages (:mod:`fleet.record.foxglove`, a channel sink of
the writer) at the rates of ``[record]``: ``/fleet/scene`` (foxglove.SceneUpdate), ``/tf``
(foxglove.FrameTransform), ``/fleet/log`` (foxglove.Log, every event) and ``/fleet/plot``
(fleet.Plot, flat JSON).

The per-step channel is msgpack because JSON's float formatting costs ~30 us a step, more than
the whole simulation step; the rare channels are JSON so that Foxglove shows them as they are.
"""

from __future__ import annotations

import msgspec

from fleet.core.wire import Config, Event, Step, Summary

#: 4: the Foxglove channels (fleet.record.foxglove) and the scenario's [record]
RECORD_VERSION = 4
PROFILE = "fleet"
TOPIC_CONFIG = "/fleet/config"
TOPIC_STEP = "/fleet/step"
TOPIC_EVENTS = "/fleet/events"
TOPIC_SUMMARY = "/fleet/summary"
RAW_PREFIX = "/raw/"

#: each record channel: its message type, schema name and encoding
CHANNELS: dict[str, tuple[type[msgspec.Struct], str, str]] = {
    TOPIC_CONFIG: (Config, "fleet.Config", "json"),
    TOPIC_STEP: (Step, "fleet.Step", "msgpack"),
    TOPIC_EVENTS: (Event, "fleet.Event", "json"),
    TOPIC_SUMMARY: (Summary, "fleet.Summary", "json"),
}
