"""The names the law interface had before it moved to :mod:`agent.law`, for laws written
against them (the README's "Bring your own controller" showed ``from agent.controller import
ControllerSpec, Neighbour``): such a law loads and runs unchanged. New code uses
:mod:`agent.law`."""

from __future__ import annotations

from agent.law import LawSpec as ControllerSpec
from agent.law import Neighbour

__all__ = ["ControllerSpec", "Neighbour"]
