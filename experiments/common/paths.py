"""Where the reproduction scripts run from: the repository root (the jobs' working directory), the
interpreter, the default demonstrations, a method's config section."""

from __future__ import annotations

import os
import sys

from haco_jax.config import METHODS as LEARNER_METHODS

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
PY = sys.executable


def repo_path(path: str) -> str:
    """``path`` relative to the repository (the jobs' working directory) when it lies inside it,
    so the run outputs that record it (``config.json``) name no machine's absolute paths."""
    full = os.path.abspath(path)
    return os.path.relpath(full, REPO) if full.startswith(REPO + os.sep) else full


DEFAULT_DEMOS = os.path.join("runs", "demos", "expert_36k_v2.npz")  # observation v2 (v1: expert_36k.npz)


def section(method: str) -> str:
    """The ``haco train`` config section (its ``--<section>.*`` flags, its ``config.json`` key)
    of ``method``, e.g. ``"hg_dagger"`` for ``"hg-dagger"`` (:data:`haco_jax.config.METHODS`)."""
    return LEARNER_METHODS[method].section
