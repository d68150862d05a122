"""The integration methods, by the names scenarios and the command line use (docs/integration.md).

Declared here once, with no imports, so that the scenario reader, the driver
and the simulator all name them from one place.
"""

from __future__ import annotations

LIE_DOP853 = "lie-dop853"
"""The compiled driver's Dormand--Prince 8(5,3) in RKMK form, adaptive: the default."""
RKMK4_FIXED = "rkmk4-fixed"
"""The compiled driver's classical RK4 in RKMK form, at the fixed step ``simulation.dt``."""
SCIPY_DOP853 = "dop853"
"""SciPy's DOP853 on the same compiled closed loop, in the embedding coordinates: the reference."""

COMPILED = (LIE_DOP853, RKMK4_FIXED)
"""The methods of the compiled driver (cablesus.run.integrate), which need the compiled C."""
ALL = (*COMPILED, SCIPY_DOP853)
DEFAULT = LIE_DOP853
