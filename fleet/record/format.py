"""The record's format: its version, its channels and the schema of each, shared by the
writer (:mod:`fleet.record.writer`) and the reader (:mod:`fleet.record.reader`).

Channels (``log_time`` is sim time in ns; every schema is a JSON schema, generated from the
message's one declaration in :mod:`fleet.core.wire`):

  /fleet/config   json     fleet.Config     once: the scenario as written, its TOML text, the
                                            agents' order
  /fleet/steps    msgpack  fleet.StepBatch  many steps a message, in columns of packed
                                            little-endian arrays (fleet.record.columns): poses,
                                            commands, what each agent heard (how many, the
                                            oldest), its least c over agents, over obstacles,
                                            and c_i0, and the near pairs; O(N) a step
  /fleet/events   json     fleet.Event      violations, link drops, goals reached, ...
  /fleet/summary  json     fleet.Summary    once, at the end: with all that fleet report needs
  /raw/<key>      msgpack  (none)           networked runs: every wire message, as received

and, for viewers, Foxglove's standard messages (:mod:`fleet.record.foxglove`, a channel sink of
the writer) at the rates of ``[record]``: ``/fleet/scene`` (foxglove.SceneUpdate), ``/tf``
(foxglove.FrameTransforms), ``/fleet/log`` (foxglove.Log, every event) and ``/fleet/plot``
(fleet.Plot, flat JSON).

The step channel is msgpack of packed arrays: JSON's float formatting alone costs more than a
simulation step, and per-agent maps cost more than the arrays' bytes; the rare channels are
JSON so that Foxglove shows them as they are.
"""

from __future__ import annotations

import msgspec

from fleet.core.wire import Config, Event, StepBatch, Summary

#: 5: the steps in columnar batches, O(N) a step (per-agent least c, near pairs, what each
#: agent heard summed up), the config as written, the summary with the report's numbers;
#: 4: the Foxglove channels and the scenario's [record]
RECORD_VERSION = 5
#: the oldest version this build reads
OLDEST_READ = 5
PROFILE = "fleet"
TOPIC_CONFIG = "/fleet/config"
TOPIC_STEPS = "/fleet/steps"
#: the per-step channel of versions 2 to 4 (one message a step, every pair's c)
TOPIC_STEP_V4 = "/fleet/step"
TOPIC_EVENTS = "/fleet/events"
TOPIC_SUMMARY = "/fleet/summary"
RAW_PREFIX = "/raw/"

#: each record channel: its message type, schema name and encoding
CHANNELS: dict[str, tuple[type[msgspec.Struct], str, str]] = {
    TOPIC_CONFIG: (Config, "fleet.Config", "json"),
    TOPIC_STEPS: (StepBatch, "fleet.StepBatch", "msgpack"),
    TOPIC_EVENTS: (Event, "fleet.Event", "json"),
    TOPIC_SUMMARY: (Summary, "fleet.Summary", "json"),
}
