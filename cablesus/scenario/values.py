"""Values read out of TOML documents, each refused in one line that names its key.

Scenario files (cablesus.scenario.config), their [simulation] settings
(cablesus.scenario.settings), the controller tables (cablesus.scenario.control) and sweep files
(cablesus.sweep) all read through these, so a mistake reads the same
everywhere: ``ScenarioError("gains.k1", "must be > 0, got -1")``.
"""

from __future__ import annotations

import math
import re
import sys
from collections.abc import Collection
from dataclasses import field, fields
from pathlib import Path
from typing import Any

import numpy as np

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROT_TOL = 1e-6
"""|R^T R - I| <= ROT_TOL and det R > 0 for a rotation; accepted ones are re-orthonormalized (polar factor)."""


class ScenarioError(ValueError):
    """A bad scenario: ``key`` names the entry, the message says why."""

    def __init__(self, key: str, reason: str) -> None:
        super().__init__(f"{key}: {reason}")
        self.key, self.reason = key, reason


_TOKEN = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)$")
"""One step of a key: a name and any [index] after it."""


def key_path(key: str) -> list[str | int]:
    """A scenario key split into its steps: ``quadrotor[1].inertia[0][2]`` -> quadrotor, 1, inertia, 0, 2."""
    parts: list[str | int] = []
    for tok in key.split("."):
        m = _TOKEN.match(tok)
        if not m:
            raise ScenarioError(key, "not a scenario key (expected e.g. gains.k1, initial.r_b[0], "
                                     "quadrotor[1].mass)")
        parts.append(m.group(1))
        parts += [int(i) for i in re.findall(r"\[(\d+)\]", m.group(2))]
    return parts


def put(doc: dict[str, Any], key: str, value: Any) -> None:
    """Set ``key`` in ``doc``, making the tables on its path (a ``[[quadrotor]]`` entry must exist)."""
    *head, last = key_path(key)
    node: Any = doc
    for part in head:
        node = node.setdefault(part, {}) if isinstance(part, str) else node[part]
    node[last] = value


def get(doc: dict[str, Any], key: str) -> Any:
    """The value at ``key`` in ``doc`` (a KeyError or IndexError where there is none)."""
    node: Any = doc
    for part in key_path(key):
        node = node[part]
    return node


def suggestion(key: str, allowed: Collection[str]) -> str:
    """`` (did you mean 'x'?)`` for the nearest allowed key, or nothing."""
    import difflib  # only a refusal needs it

    near = difflib.get_close_matches(key, list(allowed), n=1)
    return f" (did you mean {near[0]!r}?)" if near else ""


def check_keys(section: dict, allowed: Collection[str], where: str) -> None:
    """Refuse the first key of ``section`` that is not ``allowed`` (``where`` prefixes its name)."""
    for key in section:
        if key not in allowed:
            raise ScenarioError(f"{where}{key}", "unknown key" + suggestion(key, allowed))


def read_number(value: Any, key: str, positive: bool = False, allow_inf: bool = False) -> float:
    """A finite number (``allow_inf``: or +inf; ``positive``: > 0), as a float."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(key, f"must be a number, got {type(value).__name__} {value!r}")
    try:
        finite = math.isfinite(value)
    except OverflowError:  # TOML integers have no size limit
        finite = False
    if allow_inf and value == math.inf:
        return math.inf
    if not finite:
        raise ScenarioError(key, f"must be finite, got {str(value)[:20]}")
    if positive and value <= 0:
        raise ScenarioError(key, f"must be > 0, got {value!r}")
    return float(value)


def read_array(value: Any, shape: tuple[int, ...], key: str) -> np.ndarray:
    """An array of finite numbers of exactly ``shape``."""
    try:
        arr = np.array(value, dtype=object)
    except ValueError:
        arr = None
    if arr is None or arr.shape != shape:
        got = "a ragged list" if arr is None else f"shape {arr.shape}" if arr.shape else repr(value)
        raise ScenarioError(key, f"must be an array of shape {shape}, got {got}")
    out = np.empty(shape)
    for idx in np.ndindex(*shape):
        out[idx] = read_number(arr[idx], key)
    return out


def read_inertia(value: Any, key: str) -> np.ndarray:
    """A rigid body's inertia: symmetric, positive definite, its principal moments a triangle."""
    J = read_array(value, (3, 3), key)
    scale = np.abs(J).max()
    if np.abs(J - J.T).max() > 1e-9 * max(scale, 1e-300):
        raise ScenarioError(key, "must be symmetric")
    ev = np.linalg.eigvalsh(J)
    if ev.min() <= 0:
        raise ScenarioError(key, f"must be positive definite (eigenvalues {np.round(ev, 12).tolist()})")
    a, b, c = np.sort(ev)
    if c > a + b + 1e-9 * c:
        raise ScenarioError(key, f"principal moments {[a, b, c]} violate the triangle inequality "
                                 "(no rigid body has them)")
    return J


def setting(default: Any, rule: str | tuple[str, ...], unit: str, doc: str, driver: bool = True) -> Any:
    """One declared setting of a table (a dataclass field): its default, rule ("positive",
    "positive_or_inf", "count" (an integer >= 2), "steps" (an integer >= 1), or the allowed choices), unit and
    meaning; ``driver``: a keyword of the
    integration driver (cablesus.run.integrate)."""
    return field(default=default, metadata={"rule": rule, "unit": unit, "doc": doc, "driver": driver})


def read_table(cls, section: dict[str, Any], where: str) -> dict[str, Any]:
    """Each declared field of ``cls`` (``setting``) read from a merged table and checked by its rule."""
    values = {}
    for f in fields(cls):
        key, rule, value = f"{where}.{f.name}", f.metadata["rule"], section[f.name]
        if isinstance(rule, tuple):
            if value not in rule:
                raise ScenarioError(key, f"must be one of {', '.join(rule)}, got {value!r}"
                                    + suggestion(str(value), rule))
            values[f.name] = value
        elif rule in ("count", "steps"):
            least = 2 if rule == "count" else 1
            if isinstance(value, bool) or not isinstance(value, int) or value < least:
                raise ScenarioError(key, f"must be an integer >= {least}, got {value!r}")
            values[f.name] = value
        else:
            values[f.name] = read_number(value, key, positive=True, allow_inf=rule == "positive_or_inf")
    return values


def read_rotation(value: Any, key: str) -> np.ndarray:
    """A rotation matrix to ROT_TOL, returned exactly orthonormal."""
    R = read_array(value, (3, 3), key)
    err = np.abs(R.T @ R - np.eye(3)).max()
    if err > ROT_TOL or np.linalg.det(R) <= 0:
        raise ScenarioError(key, f"must be a rotation matrix (|R^T R - I| = {err:.1e} > {ROT_TOL:g} "
                                 f"or det R = {np.linalg.det(R):.3g} <= 0)")
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt


def read_toml(path: str | Path, what: str = "scenario") -> dict[str, Any]:
    """Parse a TOML file; any failure is one ScenarioError naming the file."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ScenarioError(str(path), "no such file") from None
    except IsADirectoryError:
        raise ScenarioError(str(path), f"is a folder, not a {what} file") from None
    except UnicodeDecodeError:
        raise ScenarioError(str(path), "not UTF-8 text") from None
    except OSError as exc:
        raise ScenarioError(str(path), f"cannot read ({exc.strerror})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(str(path), f"malformed TOML: {exc}") from None
