"""What a run reports besides its records: events, each of one kind with one meaning.

"Slack" names one thing only: a real cable of the slack-cable model
(``simulation.cable_model = "slack"``) that is not taut.  A rigid cable whose
tension goes negative is *pushing*, which a real cable cannot do; the instant
a slack-cable model's cable leaves the taut mode is its *release*, and the
instant it snaps taut again an *impact*.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum


class EventKind(str, Enum):
    """The kinds of event; each value is the string that files and messages carry."""

    SLACK = "slack"          # an interval in which a cable of the slack-cable model is slack
    RELEASE = "release"      # a taut cable of the slack-cable model goes slack (its tension reached zero)
    IMPACT = "impact"        # slack cables snap taut (an inelastic impact)
    PUSHING = "pushing"      # an interval in which a rigid cable's tension is negative: it pushes
    CLEARANCE = "clearance"  # an interval in which two quadrotors are closer than simulation.clearance
    MPC = "mpc"              # the predictive controller fell back (a failed solve)


@dataclass
class Event:
    t: float
    kind: EventKind
    message: str
