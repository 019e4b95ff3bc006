"""What every benchmark script writes beside its table: the command line and a JSON record."""

from __future__ import annotations

import json
import os
import sys
from typing import Optional, Sequence


def command_line(script: str, argv: Optional[Sequence[str]]) -> str:
    """``python <script relative to the cwd> <args>``: the command that reproduces a result."""
    return "python " + " ".join([os.path.relpath(script)] + list(argv if argv is not None else sys.argv[1:]))


def write_json(path: str, payload: dict) -> None:
    """Write ``payload`` to ``path`` (creating its folder) and say so."""
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    with open(path, "w") as f:
        json.dump(payload, f, indent=2)
    print(f"wrote {path}")
