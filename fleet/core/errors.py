"""One exception tree for the whole project, rooted in builtins.

Every error a user can cause derives from :class:`FleetError`; the CLI maps
each class to a documented exit code (see :data:`EXIT_CODES`).
"""

from __future__ import annotations


class FleetError(Exception):
    """Base of every error fleet raises on purpose."""

    exit_code = 3


class BadInputError(FleetError, ValueError):
    """Input from the user (a config, a CLI argument, a file) is wrong."""

    exit_code = 2


class ConfigError(BadInputError):
    """A scenario file does not validate. ``problems`` lists ``(field_path, message)``."""

    def __init__(self, problems: list[tuple[str, str]], source: str = "") -> None:
        self.problems = problems
        self.source = source
        where = f"{source}: " if source else ""
        lines = [f"{where}{path}: {msg}" if path else f"{where}{msg}" for path, msg in problems]
        super().__init__("\n".join(lines))

    def __reduce__(self) -> tuple[type[ConfigError], tuple[list[tuple[str, str]], str]]:
        # picklable as itself (a worker process raises it, the parent re-raises it)
        return (type(self), (self.problems, self.source))


class InfeasibleScenarioError(ConfigError):
    """The scenario validates but cannot be run (a start outside O, overlapping starts, ...)."""


class RecordError(BadInputError):
    """An MCAP record is missing, unreadable or not a fleet record."""


class WireError(FleetError, ValueError):
    """A message on the wire could not be decoded. Counted and dropped, never fatal."""


class TransportError(FleetError):
    """Zenoh could not be configured or opened."""

    exit_code = 3


class MissingExtraError(FleetError):
    """A command needs an optional extra that is not installed (e.g. ``fleet plot``)."""

    exit_code = 3


class LaunchError(FleetError):
    """A process of a networked run failed to start, to get ready or to finish."""

    exit_code = 3


#: Exit codes of every ``fleet`` command.
EXIT_CODES: dict[int, str] = {
    0: "success: every agent reached its goal with no violation (or the command did its job)",
    1: "the run finished but an agent missed its goal or a constraint was violated",
    2: "bad input: a config, a CLI argument or a record file is wrong",
    3: "runtime failure: a process crashed or timed out, Zenoh could not be opened, the record "
    "is incomplete, or an optional extra is missing",
    130: "interrupted by Ctrl-C or SIGTERM (the record is finished and readable)",
}
