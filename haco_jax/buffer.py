"""NumPy ring buffer of HACO transitions with takeover-aware sampling (docs/design.md §2, §3).

Rows (``O`` obs dim, ``A`` action dim):

=================  =========  =================================================================
field              shape      meaning
=================  =========  =================================================================
obs                (O,)       observation s_t
agent_action       (A,)       the agent's proposal a_n
behavior_action    (A,)       the executed action a_b (= a_h under takeover, else a_n)
human_action       (A,)       the human's action a_h (zeros when the human did not act)
takeover           ()         1.0 when the human overrode the agent at this step
intervention_cost  ()         C_t, non-zero only on the first step of a takeover
next_obs           (O,)       s_{t+1}
terminated         ()         1.0 on a true terminal (bootstrap masked)
truncated          ()         1.0 on a time-limit end (bootstrap kept)
reward             ()         env reward (baselines / logging only; HACO never reads it)
env_cost           ()         env safety cost (baselines / logging only)
=================  =========  =================================================================

Everything is stored as float32.
"""

from __future__ import annotations

import os
import tempfile
from typing import Mapping, Optional, Sequence

import numpy as np

FIELDS = (
    "obs",
    "agent_action",
    "behavior_action",
    "human_action",
    "takeover",
    "intervention_cost",
    "next_obs",
    "terminated",
    "truncated",
    "reward",
    "env_cost",
)


def field_shapes(obs_dim: int, act_dim: int) -> dict[str, tuple[int, ...]]:
    """Per-row shape of every field."""
    shapes: dict[str, tuple[int, ...]] = {}
    for name in FIELDS:
        if name in ("obs", "next_obs"):
            shapes[name] = (obs_dim,)
        elif name.endswith("action"):
            shapes[name] = (act_dim,)
        else:
            shapes[name] = ()
    return shapes


class ReplayBuffer:
    """Fixed-capacity ring buffer; the oldest rows are overwritten once full."""

    def __init__(self, capacity: int, obs_dim: int, act_dim: int):
        if capacity < 1 or obs_dim < 1 or act_dim < 1:
            raise ValueError(f"capacity, obs_dim and act_dim must be positive, got {capacity}, {obs_dim}, {act_dim}")
        self.capacity = int(capacity)
        self.obs_dim = int(obs_dim)
        self.act_dim = int(act_dim)
        self.shapes = field_shapes(self.obs_dim, self.act_dim)
        # np.zeros maps pages lazily: a large capacity costs memory only as rows are written.
        self.data = {k: np.zeros((self.capacity, *s), np.float32) for k, s in self.shapes.items()}
        self.size = 0  # rows held
        self.pointer = 0  # next slot to write
        self.total_added = 0

    def __len__(self) -> int:
        return self.size

    # -- writing -----------------------------------------------------------------------------
    def _validate(self, rows: Mapping[str, np.ndarray], batched: bool) -> tuple[dict, int]:
        missing = [k for k in FIELDS if k not in rows]
        if missing:
            raise ValueError(f"buffer row is missing fields {missing}")
        unknown = [k for k in rows if k not in self.shapes]
        if unknown:
            raise ValueError(f"unknown buffer fields {unknown}; expected {list(FIELDS)}")
        arrays, count = {}, None
        for name in FIELDS:
            value = np.asarray(rows[name], dtype=np.float32)
            expected = self.shapes[name]
            if batched:
                if value.ndim != len(expected) + 1 or value.shape[1:] != expected:
                    raise ValueError(f"field {name!r} has shape {value.shape}, expected (N, *{expected})")
                if count is None:
                    count = value.shape[0]
                elif value.shape[0] != count:
                    raise ValueError(f"field {name!r} has {value.shape[0]} rows, other fields have {count}")
            elif value.shape != expected:
                raise ValueError(f"field {name!r} has shape {value.shape}, expected {expected}")
            if not np.all(np.isfinite(value)):
                raise ValueError(f"field {name!r} holds non-finite values")
            arrays[name] = value
        return arrays, (count if batched else 1)

    def add(self, **row: np.ndarray) -> None:
        """Append one transition; keyword per field (see module docstring)."""
        arrays, _ = self._validate(row, batched=False)
        i = self.pointer
        for name, value in arrays.items():
            self.data[name][i] = value
        self._advance(1)

    def add_batch(self, rows: Mapping[str, np.ndarray]) -> None:
        """Append ``N`` transitions given as arrays with a leading ``N`` axis."""
        arrays, count = self._validate(rows, batched=True)
        skipped = max(count - self.capacity, 0)  # only the newest `capacity` rows survive
        idx = (self.pointer + skipped + np.arange(count - skipped)) % self.capacity
        for name, value in arrays.items():
            self.data[name][idx] = value[skipped:]
        self._advance(count)

    def _advance(self, count: int) -> None:
        self.pointer = (self.pointer + count) % self.capacity
        self.size = min(self.size + count, self.capacity)
        self.total_added += count

    # -- reading -----------------------------------------------------------------------------
    def sample_indices(self, batch_size: int, rng: np.random.Generator, takeover_fraction: float = 0.0) -> np.ndarray:
        """Row indices of one batch, drawn with replacement.

        With ``takeover_fraction = f > 0``: ``round(f * batch_size)`` rows come uniformly from
        the takeover rows and the rest uniformly from the agent rows, as the official release
        samples its human and agent buffers (so the conservative term sees a steady share of
        takeover rows however rare they are); if one side is empty the whole batch comes from
        the other. ``f = 0`` samples uniformly over all rows.
        """
        if self.size == 0:
            raise ValueError("cannot sample from an empty buffer")
        if batch_size < 1:
            raise ValueError(f"batch_size must be positive, got {batch_size}")
        if not 0.0 <= takeover_fraction <= 1.0:
            raise ValueError(f"takeover_fraction must lie in [0, 1], got {takeover_fraction}")
        if takeover_fraction == 0.0:
            return rng.integers(0, self.size, size=batch_size)
        is_takeover = self.data["takeover"][: self.size] > 0.5
        takeover_rows = np.flatnonzero(is_takeover)
        agent_rows = np.flatnonzero(~is_takeover)
        if len(agent_rows) == 0:
            n_takeover = batch_size
        elif len(takeover_rows) == 0:
            n_takeover = 0
        else:
            n_takeover = int(round(takeover_fraction * batch_size))
        parts = []
        if n_takeover:
            parts.append(takeover_rows[rng.integers(0, len(takeover_rows), size=n_takeover)])
        if batch_size - n_takeover:
            parts.append(agent_rows[rng.integers(0, len(agent_rows), size=batch_size - n_takeover)])
        return np.concatenate(parts)

    def gather(self, indices: np.ndarray, fields: Optional[Sequence[str]] = None) -> dict[str, np.ndarray]:
        """The rows at ``indices`` (any integer shape ``S``) as a dict of arrays of shape
        ``S + field shape``; ``fields`` (default: all) selects which fields to copy."""
        names = FIELDS if fields is None else fields
        return {name: self.data[name][indices] for name in names}

    def takeover_starts(self, indices: np.ndarray) -> np.ndarray:
        """1.0 where the row at ``indices`` (any integer shape) is the first step of a takeover:
        a takeover row whose predecessor in time (the row written just before it) is no takeover,
        ended an episode (``terminated`` or ``truncated``) or is not held (the oldest row). The
        rows are written in time order, so the predecessor of row ``i`` is row ``i - 1`` (mod
        ``capacity``). Float32, the shape of ``indices``."""
        indices = np.asarray(indices)
        takeover = self.data["takeover"][indices] > 0.5
        oldest = self.pointer if self.size == self.capacity else 0
        prev = (indices - 1) % self.capacity
        prev_running = (self.data["terminated"][prev] < 0.5) & (self.data["truncated"][prev] < 0.5)
        continued = (indices != oldest) & prev_running & (self.data["takeover"][prev] > 0.5)
        return (takeover & ~continued).astype(np.float32)

    def sample(
        self, batch_size: int, rng: np.random.Generator, takeover_fraction: float = 0.0
    ) -> dict[str, np.ndarray]:
        """A batch dict (every field) drawn as in :meth:`sample_indices`."""
        return self.gather(self.sample_indices(batch_size, rng, takeover_fraction))

    def sample_many(
        self, count: int, batch_size: int, rng: np.random.Generator, takeover_fraction: float = 0.0
    ) -> dict[str, np.ndarray]:
        """``count`` batches stacked on a leading axis (for ``update_many``)."""
        return self.gather(self.sample_many_indices(count, batch_size, rng, takeover_fraction))

    def sample_many_indices(
        self, count: int, batch_size: int, rng: np.random.Generator, takeover_fraction: float = 0.0
    ) -> np.ndarray:
        """``(count, batch_size)`` row indices: ``count`` draws of :meth:`sample_indices`."""
        return np.stack([self.sample_indices(batch_size, rng, takeover_fraction) for _ in range(count)])

    # -- persistence -------------------------------------------------------------------------
    _COUNTERS = ("capacity", "obs_dim", "act_dim", "size", "pointer", "total_added")

    def state_arrays(self, prefix: str = "") -> dict[str, np.ndarray]:
        """The buffer as a flat ``name -> numpy array`` dict (for ``Checkpointer.save(arrays=)``):
        the counters ``capacity, obs_dim, act_dim, size, pointer, total_added`` as 0-d int64
        arrays and every field's held rows (``[:size]``, views, no copy). Keys get ``prefix``."""
        out = {prefix + name: np.asarray(getattr(self, name), np.int64) for name in self._COUNTERS}
        for name, values in self.data.items():
            out[prefix + name] = values[: self.size]
        return out

    @classmethod
    def from_state_arrays(cls, arrays: Mapping[str, np.ndarray], prefix: str = "") -> "ReplayBuffer":
        """Inverse of :meth:`state_arrays` (keys without ``prefix`` are ignored): the same rows,
        pointer and counters. Raises ``ValueError`` (one line) on a missing key or a bad shape."""
        missing = [prefix + k for k in (*cls._COUNTERS, *FIELDS) if prefix + k not in arrays]
        if missing:
            raise ValueError(f"saved buffer is missing {missing}")
        counters = {k: int(np.asarray(arrays[prefix + k])) for k in cls._COUNTERS}
        buffer = cls(counters["capacity"], counters["obs_dim"], counters["act_dim"])
        size = counters["size"]
        if not 0 <= size <= buffer.capacity or not 0 <= counters["pointer"] < buffer.capacity:
            raise ValueError(
                f"saved buffer has size {size}, pointer {counters['pointer']} for capacity {buffer.capacity}"
            )
        for name in FIELDS:
            values = np.asarray(arrays[prefix + name])
            if values.shape != (size, *buffer.shapes[name]):
                raise ValueError(
                    f"saved field {name!r} has shape {values.shape}, expected {(size, *buffer.shapes[name])}"
                )
            buffer.data[name][:size] = values
        buffer.size = size
        buffer.pointer = counters["pointer"]
        buffer.total_added = counters["total_added"]
        return buffer

    def save(self, path: str | os.PathLike) -> None:
        """Write the held rows to ``path`` (``.npz``, the :meth:`state_arrays` keys) atomically:
        temp file + rename."""
        path = os.fspath(path)
        directory = os.path.dirname(os.path.abspath(path))
        os.makedirs(directory, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=directory, suffix=".tmp.npz")
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, **self.state_arrays())
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise

    @classmethod
    def load(cls, path: str | os.PathLike) -> "ReplayBuffer":
        """Inverse of :meth:`save`: the same rows, pointer and counters."""
        with np.load(os.fspath(path)) as f:
            return cls.from_state_arrays({k: f[k] for k in f.files})


def load_demos(path: str, obs_dim: Optional[int] = None, act_dim: Optional[int] = None, flag: str = "demos"):
    """The demonstration buffer at ``path`` (a :meth:`ReplayBuffer.save` ``.npz``, written by
    ``experiments/collect_demos.py``): the one loader of demonstrations (BC, CQL, GAIL, the
    HG-DAgger / IWR warm-up). ``FileNotFoundError`` / ``ValueError`` with one line naming
    ``flag`` when none is named, it is missing, not a buffer, empty or (given ``obs_dim`` and
    ``act_dim``) of other dimensions than the env."""
    if not path:
        raise ValueError(f"{flag} is required: the expert demonstrations, a ReplayBuffer .npz "
                         "(experiments/collect_demos.py writes runs/demos/expert_36k.npz)")  # fmt: skip
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{flag} {path}: not found (make one with experiments/collect_demos.py)")
    try:
        buffer = ReplayBuffer.load(path)
    except Exception as err:  # noqa: BLE001 -- zip / npz / missing-field errors of a wrong file
        raise ValueError(f"{flag} {path}: not a ReplayBuffer .npz ({err})") from None
    if len(buffer) == 0:
        raise ValueError(f"{flag} {path}: holds no transitions")
    if obs_dim is not None and (buffer.obs_dim, buffer.act_dim) != (obs_dim, act_dim):
        raise ValueError(f"{flag} {path}: demonstrations have obs dim {buffer.obs_dim} and action dim "
                         f"{buffer.act_dim}, the env has {obs_dim} and {act_dim}")  # fmt: skip
    return buffer


def buffer_row(obs, agent_action, executed, decision, next_obs, terminated, truncated, reward, env_cost) -> dict:
    """One replay-buffer row (:data:`FIELDS`) of an env step: the agent's proposal, the action
    executed and the gate's ``decision`` (``human_action`` zero unless the human drove the step)."""
    human = decision.human_action if decision.takeover else np.zeros_like(agent_action)
    return {
        "obs": obs, "agent_action": agent_action, "behavior_action": executed, "human_action": human,
        "takeover": float(decision.takeover), "intervention_cost": decision.cost, "next_obs": next_obs,
        "terminated": float(terminated), "truncated": float(truncated), "reward": float(reward),
        "env_cost": env_cost,
    }  # fmt: skip
