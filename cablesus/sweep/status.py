"""A run's classification: the statuses the package doc lists, each with its colour in the convergence map."""

from __future__ import annotations

from cablesus.driver_contract import NamedEnum, Status


class RunStatus(NamedEnum):
    """A run's classification (the doc of cablesus.sweep), with its colour in the convergence map."""

    DIVERGED = "diverged"
    STALLED = "stalled"
    SINGULAR = "singular"
    NOT_CONVERGED = "not_converged"
    PUSHING = "pushing"
    CONVERGED = "converged"
    INVALID = "invalid"

    @property
    def colour(self) -> str:
        """Its colour in the convergence map (every status has one, so none vanishes from the map)."""
        return {"diverged": "tab:red", "stalled": "tab:brown", "singular": "tab:purple",
                "not_converged": "tab:orange", "pushing": "tab:olive", "converged": "tab:green",
                "invalid": "tab:gray"}[self.value]


def failure_kind(driver_status: str) -> str:
    """The failure a run's stop means ("" for none), from its Status, never from its message: every stop but
    a singular command or a stall is a divergence."""
    if driver_status == Status.DONE:
        return ""
    if driver_status in (Status.SINGULAR, Status.STALLED):
        return RunStatus(driver_status).value
    return RunStatus.DIVERGED.value
