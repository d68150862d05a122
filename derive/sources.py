"""What the generated artifacts are built from, and its hash (no SymPy needed to compute it).

The runtime keys a derived family in its cache by this hash, so a change to
the derivation re-derives the families for N != 3 on their next use.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# derive/ derives and generates only, and imports nothing of the runtime but the layout contract
# (the package cablesus/layout/: the layouts and their kinds in CasADi); paper.py is only checked against, and
# toolchain.py only guards the versions: neither shapes the output
SOURCES = sorted([*(p for p in (ROOT / "derive").glob("*.py") if p.name not in ("paper.py", "toolchain.py")),
                  *(ROOT / "cablesus" / "layout").glob("*.py")])


def sources_hash() -> str:
    h = hashlib.sha256()
    for path in SOURCES:
        h.update(path.relative_to(ROOT).as_posix().encode() + b"\0")
        h.update(path.read_bytes() + b"\0")
    return h.hexdigest()
