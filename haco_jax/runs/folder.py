"""One run folder and every file the trainer writes into it (:class:`RunDir`).

Layout of ``runs/<name>/``:

* ``config.json``: the full :class:`~haco_jax.config.ExperimentConfig` of the run; settings
  changed on resume are listed under ``"overrides"`` with the env step they took effect;
* ``metrics.csv``: one row per training episode (``\\n`` line endings, one header);
* ``eval.json``: ``{"history": [...], "final": {...}, "reports": {step: {...}}, "wall_s": [...]}``;
* ``summary.json``: the run's totals (:meth:`haco_jax.loop.Trainer.finish`);
* ``checkpoints/<step>/``, ``policy.msgpack``, ``critics.msgpack`` (HACO: what ``haco plot
  --q-map`` reads where no checkpoint is kept), ``curves.png``, ``tb/`` (TensorBoard), ``.lock``.

Every JSON file is written atomically (a temporary file renamed over the old one), so a crash
leaves the previous version, never half a file. Paths inside the files are relative to the run
folder.
"""

from __future__ import annotations

import csv
import json
import os
from typing import Any, Optional, Sequence

CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.csv"
EVAL_FILE = "eval.json"
SUMMARY_FILE = "summary.json"
POLICY_FILE = "policy.msgpack"  # the final actor (haco_jax.runs.policy_file)
CRITICS_FILE = "critics.msgpack"  # HACO's final proxy Q and Q_int (haco_jax.runs.policy_file.save_critics)


def write_text_atomic(path: str, text: str) -> None:
    """Write ``text`` to ``path`` via a temporary file and a rename (line endings as given)."""
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w", newline="") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_json_atomic(path: str, payload: Any) -> None:
    """Write ``payload`` as indented JSON to ``path`` atomically (:func:`write_text_atomic`)."""
    write_text_atomic(path, json.dumps(payload, indent=2))


def read_json(path: str) -> Any:
    """The JSON of ``path``; a missing or unreadable file is a one-line ``ValueError``."""
    try:
        with open(path) as f:
            return json.load(f)
    except FileNotFoundError:
        raise ValueError(f"{path} does not exist") from None
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"{path} is unreadable: {err}") from None


def check_writable(folder: str, hint: str = "") -> None:
    """Raise ``PermissionError`` (one line, ending in ``hint``) unless a file can be created in
    ``folder`` (an existing folder): a probe file is created and removed again, so a read-only
    file system or folder is caught whoever runs it (``os.access`` says yes to root)."""
    probe = os.path.join(folder, f".write-probe-{os.getpid()}")
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except OSError as err:
        raise PermissionError(f"cannot write into {folder} ({err.strerror}){hint}") from None
    os.close(fd)
    os.unlink(probe)


def check_run_folder(path: str, resume: bool) -> None:
    """What a training run's folder ``path`` must be, checked before anything is built (no JAX;
    one-line errors): a fresh run's folder holds no run yet (``FileExistsError``) and it, or the
    nearest folder above it that exists, is writable; a resumed one has ``config.json``
    (``FileNotFoundError``) and is writable (``PermissionError``); no other live process holds
    its lock (:class:`~haco_jax.runs.lock.RunLockedError`)."""
    from haco_jax.runs.lock import RunLock, held_by_other

    path = os.path.abspath(path)
    if resume:
        if not os.path.isdir(path):
            raise FileNotFoundError(f"{path} does not exist: nothing to resume")
        if not os.path.exists(os.path.join(path, CONFIG_FILE)):
            raise FileNotFoundError(f"{path} has no {CONFIG_FILE}: not a run folder")
        check_writable(path, "; a run is resumed in place: copy the folder somewhere writable and resume the copy")
    else:
        if os.path.exists(os.path.join(path, METRICS_FILE)):
            RunDir(path, (), resume=False)  # raises its FileExistsError
        existing = path
        while not os.path.exists(existing):
            existing = os.path.dirname(existing)
        if not os.path.isdir(existing):
            raise FileExistsError(f"{existing} is a file, so the run folder {path} cannot be made there")
        check_writable(existing, "; pick a writable --run.run_root")
    info = held_by_other(path) if os.path.isdir(path) else None
    if info is not None:
        from haco_jax.runs.lock import RunLockedError

        raise RunLockedError(RunLock(path)._message(info))


class RunDir:
    """The files of one run folder (see the module docstring).

    Args:
        path: the folder (created when missing).
        metric_columns: the columns of ``metrics.csv``.
        resume: ``False`` refuses a folder that already holds a run (``FileExistsError``).
    """

    def __init__(self, path: str, metric_columns: Sequence[str], resume: bool = False):
        self.path = os.path.abspath(path)
        self.metric_columns = list(metric_columns)
        self.metrics_rows = 0
        if not resume and os.path.exists(self.file(METRICS_FILE)):
            raise FileExistsError(
                f"{self.path} already holds a run; pick another --run.name, or continue it with "
                f'--resume {self.path} (make run ARGS="--resume {self.path}")'
            )
        if resume and not os.path.exists(self.file(CONFIG_FILE)):
            raise FileNotFoundError(f"{self.path} has no {CONFIG_FILE}: not a run folder")
        os.makedirs(self.path, exist_ok=True)
        self._lock = None
        self.tb = None

    def file(self, name: str) -> str:
        return os.path.join(self.path, name)

    def relative(self, path: str) -> str:
        """``path`` relative to the run folder (what the run's files name)."""
        return os.path.relpath(os.path.abspath(path), self.path)

    # ------------------------------------------------------------------------------ lock
    def lock(self) -> None:
        """Take the folder's writer lock (:mod:`haco_jax.runs.lock`): a second writer is refused."""
        from haco_jax.runs.lock import RunLock

        self._lock = RunLock(self.path)
        self._lock.acquire()

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()
            self.tb = None
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    # ------------------------------------------------------------------------------ config
    def write_config(self, config: dict) -> None:
        write_json_atomic(self.file(CONFIG_FILE), config)

    def read_config(self) -> dict:
        return read_json(self.file(CONFIG_FILE))

    # ------------------------------------------------------------------------------ metrics
    def start_metrics(self) -> None:
        """A fresh ``metrics.csv`` with its header."""
        with open(self.file(METRICS_FILE), "w", newline="") as f:
            csv.DictWriter(f, fieldnames=self.metric_columns, lineterminator="\n").writeheader()
        self.metrics_rows = 0

    def append_metrics(self, row: dict) -> None:
        """Append one episode row (missing columns empty, extra keys ignored)."""
        with open(self.file(METRICS_FILE), "a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self.metric_columns, extrasaction="ignore", lineterminator="\n")
            writer.writerow({k: row.get(k, "") for k in self.metric_columns})
        self.metrics_rows += 1

    def truncate_metrics(self, rows: int) -> None:
        """Keep the header and the first ``rows`` rows (what a checkpoint had seen); normalises
        line endings. Atomic."""
        path = self.file(METRICS_FILE)
        lines = []
        if os.path.exists(path):
            with open(path, newline="") as f:
                lines = f.read().splitlines()  # drops "\n" and "\r\n" alike
        if not lines:  # missing or empty: just the header
            lines = [",".join(self.metric_columns)]
        write_text_atomic(path, "\n".join(lines[: rows + 1]) + "\n")
        self.metrics_rows = min(rows, len(lines) - 1)

    # ------------------------------------------------------------------------------ results
    def write_eval(self, history: list, final: Optional[dict], reports: dict) -> None:
        def strip(r):
            return {k: v for k, v in r.items() if k != "wall_s"}

        write_json_atomic(
            self.file(EVAL_FILE),
            {
                "history": [strip(r) for r in history],
                "final": strip(final) if final else None,
                "reports": reports,
                "wall_s": [r.get("wall_s") for r in history],
            },
        )

    def write_final(self, summary: dict) -> None:
        """A run's last files (at its end or interruption): ``summary.json``, the TensorBoard
        events flushed, ``curves.png``."""
        write_json_atomic(self.file(SUMMARY_FILE), summary)
        self.flush()
        self.plot()

    def plot(self) -> None:
        """``curves.png``; a plotting error is a warning, never a lost run."""
        try:
            from haco_jax.evaluation.plotting import plot_run

            plot_run(self.path)
        except Exception as err:
            print(f"warning: could not plot {self.path}: {err}")

    # ------------------------------------------------------------------------------ TensorBoard
    def open_tensorboard(self) -> None:
        from tensorboardX import SummaryWriter

        self.tb = SummaryWriter(self.file("tb"))

    def scalars(self, prefix: str, values: dict, step: int, skip: Sequence[str] = ()) -> None:
        """Write the numeric entries of ``values`` as ``<prefix>/<key>`` (no-op without TensorBoard)."""
        if self.tb is None:
            return
        for key, value in values.items():
            if key not in skip and isinstance(value, (int, float)) and not isinstance(value, bool):
                self.tb.add_scalar(f"{prefix}/{key}", value, step)

    def flush(self) -> None:
        if self.tb is not None:
            self.tb.flush()
