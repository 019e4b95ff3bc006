"""JSON-able random-generator state for gate state dicts (:meth:`HumanGate.state_dict`).

Re-exported by :mod:`haco_jax.human.gate`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["rng_state_from_json", "rng_state_to_json"]

_SAFE_INT = 2**53  # larger ints are written as hex strings (JSON readers with 64-bit / double ints)


def rng_state_to_json(rng: np.random.Generator) -> dict:
    """``rng.bit_generator.state`` as plain JSON values: numpy ints/arrays become Python ints/lists
    and ints of magnitude >= 2**53 (PCG64's 128-bit state) hex strings ``"0x..."``."""

    def enc(v):
        if isinstance(v, dict):
            return {str(k): enc(x) for k, x in v.items()}
        if isinstance(v, np.ndarray):
            return [enc(x) for x in v.tolist()]
        if isinstance(v, (list, tuple)):
            return [enc(x) for x in v]
        if isinstance(v, (bool, np.bool_)):
            return bool(v)
        if isinstance(v, (int, np.integer)):
            v = int(v)
            return v if abs(v) < _SAFE_INT else ("-" if v < 0 else "") + hex(abs(v))
        if isinstance(v, (float, np.floating)):
            return float(v)
        return v

    return enc(rng.bit_generator.state)


def rng_state_from_json(rng: np.random.Generator, state: dict) -> None:
    """Restore ``rng``'s bit-generator state from :func:`rng_state_to_json`'s output."""

    def dec(v):
        if isinstance(v, dict):
            return {k: dec(x) for k, x in v.items()}
        if isinstance(v, list):
            return [dec(x) for x in v]
        if isinstance(v, str) and v.lstrip("-").startswith("0x"):
            return int(v, 16)
        return v

    rng.bit_generator.state = dec(state)
