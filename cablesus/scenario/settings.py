"""The ``[simulation]`` table of a scenario: how a run is integrated, recorded and stopped."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from cablesus.run import integrators
from cablesus.scenario.values import ScenarioError, read_table, setting

CABLE_MODELS = ("rigid", "slack")
"""The cable models: the paper's rigid links, or cables that go slack (docs/slack.md)."""


@dataclass
class Settings:
    """The run's ``[simulation]`` settings, each declared once: the default document, the reader and its
    one-line errors, the command-line overrides and the driver's keywords all come from these fields."""

    t_final: float = setting(20.0, "positive", "s", "simulated time")
    integrator: str = setting(integrators.DEFAULT, integrators.ALL, "", "integration method (docs/integration.md)",
                               driver=False)
    rtol: float = setting(1e-8, "positive", "", "relative error tolerance per step")
    atol: float = setting(1e-8, "positive", "", "absolute error tolerance per step")
    dt: float = setting(1e-4, "positive", "s", "first step (the fixed step of rkmk4-fixed)")
    dt_max: float = setting(math.inf, "positive_or_inf", "s", "largest step (inf: no cap)")
    record_dt: float = setting(0.01, "positive", "s", "spacing of the recorded states")
    min_tension_command: float = setting(1e-6, "positive", "N", "smallest |mu_i| before the cable command "
                                                                 "is singular (the run stops)")
    max_speed: float = setting(1e3, "positive_or_inf", "m/s", "divergence bound on every m/s entry")
    max_rate: float = setting(1e6, "positive_or_inf", "rad/s", "divergence bound on every rad/s entry")
    max_steps_per_second: float = setting(5e4, "positive_or_inf", "1/s", "stall budget: attempts per "
                                                                           "simulated second")
    clearance: float = setting(0.5, "positive", "m", "closest allowed pair of quadrotors (an event below)",
                                driver=False)
    cable_model: str = setting("rigid", CABLE_MODELS, "", "rigid links (the paper) or slack cables",
                                driver=False)

    @classmethod
    def from_section(cls, sim: dict[str, Any]) -> Settings:
        """Validate a merged [simulation] table, setting by setting, then across settings."""
        s = cls(**read_table(cls, sim, "simulation"))
        rtol_min = 100 * np.finfo(float).eps  # SciPy's floor: a smaller rtol cannot be met in double precision
        if s.rtol < rtol_min:
            raise ScenarioError("simulation.rtol", f"must be >= {rtol_min:.3g} (100 machine epsilons), "
                                                   f"got {s.rtol:g}")
        if s.dt_max < 1e-9:
            raise ScenarioError("simulation.dt_max", f"must be >= 1e-09 s (the step-collapse limit), "
                                                     f"got {s.dt_max:g}")
        if s.t_final / s.record_dt > 1e7:
            raise ScenarioError("simulation.record_dt", f"{s.record_dt:g} s would record "
                                                        f"{s.t_final / s.record_dt:.3g} states; at most 1e7")
        if s.cable_model == "slack" and s.integrator != integrators.LIE_DOP853:
            raise ScenarioError("simulation.integrator",
                                f"the slack cable model needs {integrators.LIE_DOP853} (its events are located "
                                f"on the dense output), got {s.integrator!r}")
        return s

    def driver(self) -> dict[str, float]:
        """The keywords of cablesus.run.integrate.integrate that these settings give."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.metadata["driver"]}
