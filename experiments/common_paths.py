"""Where the reproduction scripts run from: this checkout's ``haco_jax`` on ``sys.path``, the
repository root (the jobs' working directory), the default demonstrations, a method's config
section. Part of :mod:`common`."""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # this checkout's haco_jax

from haco_jax.config import METHODS as LEARNER_METHODS  # noqa: E402

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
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
