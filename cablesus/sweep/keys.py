"""Keys into a scenario document: the numbers a sweep axis names (``initial.r_b[0]``, ``quadrotor[1].mass``)."""

from __future__ import annotations

from typing import Any

from cablesus.scenario import values
from cablesus.scenario.values import ScenarioError


def set_key(doc: dict[str, Any], key: str, value: float) -> None:
    """Set the number ``key`` names; an off-diagonal inertia entry sets its mirror too (J stays symmetric)."""
    node: Any = doc
    parts = values.key_path(key)
    visited: list[Any] = []
    for j, part in enumerate(parts):
        visited.append(node)
        last = j == len(parts) - 1
        if isinstance(part, str):
            if not isinstance(node, dict) or part not in node:
                allowed = list(node) if isinstance(node, dict) else []
                raise ScenarioError(key, f"no such scenario key {part!r}" + values.suggestion(part, allowed))
        elif not isinstance(node, list) or part >= len(node):
            raise ScenarioError(key, f"index [{part}] out of range")
        if last:
            if isinstance(node[part], (dict, list, str)):
                raise ScenarioError(key, "must name a number (add an index for arrays, e.g. r_b[0])")
            node[part] = float(value)
            if len(parts) >= 3 and parts[-3] == "inertia" and isinstance(parts[-2], int) and parts[-2] != part:
                visited[-2][part][parts[-2]] = float(value)  # J[c][r] = J[r][c]
        else:
            node = node[part]
