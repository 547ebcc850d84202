"""A run's record on disk, kill-safe: an append-only episode log and an atomic checkpoint.

On a real robot every ball costs time, so a killed run (kill -9, a crash, a power cut) must lose
none of the balls it recorded and must continue exactly where it stopped. A run folder holds:

- the episode log (``episodes.jsonl``): one JSON object per line, one line per episode, in
  episode order. Each line is written with one ``write``, flushed and ``os.fsync``-ed before the
  episode counts as done. A kill can only leave a torn last line (no newline at its end, or text
  that does not parse); reading drops it. A bad line anywhere else is corruption and an error.
- the checkpoint (``checkpoint.pt``): the caller's state after some episode (whatever lets it
  continue exactly: weights, optimiser states, buffers, generator states) with the index of the
  next episode and the run's identity. Written to a temporary file, fsync-ed, then moved over the
  old one with ``os.replace`` (atomic), and the folder fsync-ed: the file on disk is always a
  whole checkpoint, the previous one until the new one is complete.

The order per episode is: log line, then (every episode, or every few) checkpoint. So the log
never holds fewer episodes than the checkpoint, and on resume the lines past the checkpoint (at
most those written since it, and a torn one) are cut off: the caller re-runs those episodes from
the checkpoint, which for a deterministic run gives the same lines again.

Use::

    log = RunLog(out)
    point = log.start(resume=args.resume, identity={"seed": 3, "scenario": "serve"})
    if point.state is not None:
        restore(point.state)  # what the caller gave to checkpoint()
    history = list(point.records)  # the log's records of episodes 0 .. next_episode - 1
    for i in range(point.next_episode, episodes):
        record = play(i)  # a JSON-able dict; keep wall-clock times out for byte-equal logs
        log.append(record)  # flushed and fsync-ed before it returns
        log.checkpoint(state(), next_episode=i + 1)  # atomic
    log.close()

``RunLog(out).check_resume(identity)`` says where a resume would start, or raises RunLogError
for another run's folder, without touching it (check before writing other files there).

The payload of a checkpoint is anything ``torch.save`` writes (tensors, numpy arrays, dicts of
them); it is read back with ``weights_only=False``, so only resume from folders you wrote.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import torch

LOG_FILE = "episodes.jsonl"
CHECKPOINT_FILE = "checkpoint.pt"
CHECKPOINT_FORMAT = "ttdrake-run-checkpoint-1"


class RunLogError(ValueError):
    """A run folder that cannot be resumed (corrupt log, foreign checkpoint, other run)."""


def fsync_directory(directory: Path) -> None:
    """Make a rename or a new file in ``directory`` durable (POSIX; a no-op where the platform
    cannot open a folder)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some file systems refuse fsync on a folder; the rename is still atomic
    finally:
        os.close(fd)


def write_atomic(path: str | Path, write: Callable[[BinaryIO], None]) -> None:
    """Write a file atomically: ``write(handle)`` fills ``path``'s temporary sibling, which is
    flushed, fsync-ed and moved over ``path`` (``os.replace``). A kill at any moment leaves the
    old file or the new one, never a part of either (a stale ``.tmp`` at worst)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as handle:
        write(handle)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(tmp, path)
    fsync_directory(path.parent)


def write_text_atomic(path: str | Path, text: str) -> None:
    """``write_atomic`` of a UTF-8 text."""
    write_atomic(path, lambda handle: handle.write(text.encode()))


def read_log(path: str | Path) -> tuple[list[dict], list[int], bool]:
    """The complete records of an episode log: (records, end offsets, torn).

    ``ends[k]`` is the byte offset just past record k's newline (where the file is cut to keep
    k + 1 records). ``torn`` says a last line without its newline, or one that does not parse,
    was dropped. A missing file is an empty log. A line that does not parse before the last one
    raises RunLogError (that is not what a kill leaves)."""
    path = Path(path)
    if not path.exists():
        return [], [], False
    data = path.read_bytes()
    records: list[dict] = []
    ends: list[int] = []
    start = 0
    torn = False
    while start < len(data):
        stop = data.find(b"\n", start)
        if stop < 0:  # the last line was cut mid-write
            torn = True
            break
        try:
            record = json.loads(data[start:stop])
        except ValueError as exc:
            if stop + 1 < len(data):
                raise RunLogError(f"{path}: line {len(records) + 1} is not JSON: {exc}") from exc
            torn = True  # a complete-looking last line with bad text: dropped as torn
            break
        if not isinstance(record, dict):
            raise RunLogError(f"{path}: line {len(records) + 1} is not a JSON object")
        records.append(record)
        ends.append(stop + 1)
        start = stop + 1
    return records, ends, torn


def resume_records(path: str | Path) -> list[dict]:
    """The complete records of an append-only JSONL file (an episode log, a benchmark's runs
    log), the file cut back to them where a kill tore its last line, so that the next append
    starts a line of its own (``read_log``'s rules; a missing file has none)."""
    records, ends, torn = read_log(path)
    if torn:
        with open(path, "r+b") as handle:
            handle.truncate(ends[-1] if ends else 0)
    return records


def encode_record(record: dict) -> bytes:
    """One log line: compact JSON, floats as their shortest exact repr, then a newline."""
    # json.dumps escapes a newline inside a string, so the record is one line
    return json.dumps(record, separators=(",", ":")).encode() + b"\n"


def _normalised(identity: dict | None) -> dict | None:
    """``identity`` as it reads back from a checkpoint (JSON types: tuples become lists)."""
    return None if identity is None else json.loads(json.dumps(identity))


def _differences(a: dict, b: dict, prefix: str = "") -> list[tuple[str, object, object]]:
    """(dotted path, value in a, value in b) of every leaf where two nested dicts differ."""
    out = []
    for key in sorted(set(a) | set(b)):
        x, y = a.get(key), b.get(key)
        if isinstance(x, dict) and isinstance(y, dict):
            out += _differences(x, y, f"{prefix}{key}.")
        elif x != y:
            out.append((f"{prefix}{key}", x, y))
    return out


@dataclass(frozen=True)
class ResumePoint:
    """Where a run continues: ``records`` are the log's first ``next_episode`` lines, ``state``
    the checkpoint's payload (None: from the start)."""

    next_episode: int = 0
    records: list[dict] = field(default_factory=list)
    state: Any = None
    dropped: int = 0  # log lines cut off past the checkpoint (a torn one included)


class RunLog:
    """A run folder: the episode log and the checkpoint (see the module docstring).

    ``start`` opens it (fresh, or resuming); then ``append`` per episode and ``checkpoint``
    after it; ``close`` at the end (or use it as a context manager).
    """

    def __init__(
        self,
        directory: str | Path,
        log_name: str = LOG_FILE,
        checkpoint_name: str = CHECKPOINT_FILE,
    ) -> None:
        self.directory = Path(directory)
        self.log_path = self.directory / log_name
        self.checkpoint_path = self.directory / checkpoint_name
        self.identity: dict | None = None
        self._handle: BinaryIO | None = None
        self._episodes = 0  # records in the log

    # ---- opening --------------------------------------------------------------------------------
    def start(self, resume: bool, identity: dict | None = None) -> ResumePoint:
        """Open the folder for writing and say where the run continues.

        ``resume`` False: a new run; an old log and checkpoint there are removed. ``resume``
        True: the checkpoint's state and the log's lines up to it (lines past it are cut off the
        file); with no checkpoint, the run starts from episode 0 (a run killed before its first
        checkpoint). ``identity`` (a JSON-like dict: seed, scenario, ...) is stored in every
        checkpoint and must equal the stored one on resume, so a resume with other settings
        fails instead of mixing two runs.
        """
        if self._handle is not None:
            raise RuntimeError("RunLog.start called twice")
        self.directory.mkdir(parents=True, exist_ok=True)
        self.identity = _normalised(identity)
        point = ResumePoint()
        if not resume:
            # the checkpoint first: a kill in between leaves a log alone, which resumes from 0
            for path in (self.checkpoint_path, self.log_path):
                path.unlink(missing_ok=True)
        else:
            point = self._resume_point()
        self._handle = open(self.log_path, "ab")  # closed by close()
        self._episodes = point.next_episode
        return point

    def check_resume(self, identity: dict | None = None) -> int:
        """The episode a resume with ``identity`` would start from (0: no checkpoint yet),
        changing nothing; RunLogError where ``start(resume=True, identity)`` would refuse the
        checkpoint (another run's, or not a checkpoint)."""
        blob = self._checkpoint_of(_normalised(identity))
        return 0 if blob is None else int(blob["next_episode"])

    def _checkpoint_of(self, identity: dict | None) -> dict | None:
        """The checkpoint, checked to belong to the run of ``identity`` (None: there is none)."""
        blob = self.read_checkpoint()
        if blob is not None and blob.get("identity") != identity:
            diffs = ", ".join(
                f"{path}: {a!r} there, {b!r} now"
                for path, a, b in _differences(blob.get("identity") or {}, identity or {})
            )
            raise RunLogError(
                f"{self.checkpoint_path} belongs to another run ({diffs}); use another folder"
            )
        return blob

    def _resume_point(self) -> ResumePoint:
        blob = self._checkpoint_of(self.identity)
        next_episode = 0 if blob is None else int(blob["next_episode"])
        records, ends, torn = read_log(self.log_path)
        if len(records) < next_episode:
            raise RunLogError(
                f"{self.log_path} holds {len(records)} episodes but the checkpoint is after "
                f"{next_episode}: the log was changed or lost"
            )
        keep = ends[next_episode - 1] if next_episode > 0 else 0
        dropped = len(records) - next_episode + (1 if torn else 0)
        if self.log_path.exists() and self.log_path.stat().st_size != keep:
            with open(self.log_path, "r+b") as handle:
                handle.truncate(keep)
                handle.flush()
                os.fsync(handle.fileno())
        return ResumePoint(
            next_episode=next_episode,
            records=records[:next_episode],
            state=None if blob is None else blob["state"],
            dropped=dropped,
        )

    def read_checkpoint(self) -> dict | None:
        """The checkpoint file's content ({format, next_episode, identity, state}), or None."""
        if not self.checkpoint_path.exists():
            return None
        try:
            blob = torch.load(self.checkpoint_path, map_location="cpu", weights_only=False)
        except Exception as exc:  # unpickling errors of any kind: not a checkpoint
            msg = f"{self.checkpoint_path} is not a readable checkpoint: {exc}"
            raise RunLogError(msg) from exc
        if not isinstance(blob, dict) or blob.get("format") != CHECKPOINT_FORMAT:
            raise RunLogError(f"{self.checkpoint_path} is not a run checkpoint")
        return blob

    # ---- writing --------------------------------------------------------------------------------
    @property
    def episodes(self) -> int:
        """Records in the log (those resumed included)."""
        return self._episodes

    def append(self, record: dict) -> None:
        """Append one episode's record as a line; flushed and fsync-ed before returning."""
        if self._handle is None:
            raise RuntimeError("RunLog.append before start()")
        self._handle.write(encode_record(record))
        self._handle.flush()
        os.fsync(self._handle.fileno())
        self._episodes += 1

    def checkpoint(self, state: Any, next_episode: int) -> None:
        """Atomically store ``state``, the caller's state after episode ``next_episode - 1``.
        The log must already hold that episode's line (``append`` first)."""
        if next_episode > self._episodes:
            raise ValueError(
                f"checkpoint after {next_episode} episodes, but the log holds {self._episodes}"
            )
        blob = {
            "format": CHECKPOINT_FORMAT,
            "next_episode": int(next_episode),
            "identity": self.identity,
            "state": state,
        }
        write_atomic(self.checkpoint_path, lambda handle: torch.save(blob, handle))

    def close(self) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None

    def __enter__(self) -> RunLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
