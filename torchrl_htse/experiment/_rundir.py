"""The run directory every recipe writes: config, metrics CSV, checkpoints, figures, summary.

Every file is written atomically (a temporary file in the same folder, then renamed into place), so
a crash never leaves a half-written checkpoint or config behind.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import os
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` so that readers see either the old file or the whole new one.

    Examples:
        >>> import tempfile
        >>> p = atomic_write_bytes(Path(tempfile.mkdtemp()) / "a.txt", b"hello")
        >>> p.read_bytes()
        b'hello'
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


def _jsonable(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {k: _jsonable(v) for k, v in dataclasses.asdict(obj).items()}
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, torch.Tensor):
        return obj.tolist()
    return obj


class JSONListWriter:
    """Writes a growing list of records as one JSON array, serialising each record once.

    The file is the same text as ``json.dumps(records, indent=2)``; a record already written (the same
    object at the same place) is not serialised again, so writing the whole list after each new record
    costs the new record and the write, not the whole history (``selections.json`` after every selection).

    Examples:
        >>> import json, tempfile
        >>> path = Path(tempfile.mkdtemp()) / "events.json"
        >>> events, writer = [{"iteration": 1}], JSONListWriter(path)
        >>> writer.write(events, lambda e: e)
        >>> events.append({"iteration": 2, "kept": [0, 1]})
        >>> writer.write(events, lambda e: e)
        >>> path.read_text() == json.dumps(events, indent=2)
        True
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._written: list[tuple[Any, str]] = []  # (record, its text as an element of the array)

    def write(self, records: list[Any], to_dict: Callable[[Any], Any]) -> None:
        """Write ``records`` (each turned into JSON by ``to_dict``) atomically."""
        texts = []
        for i, record in enumerate(records):
            if i < len(self._written) and self._written[i][0] is record:
                texts.append(self._written[i][1])
                continue
            text = json.dumps(_jsonable(to_dict(record)), indent=2).replace("\n", "\n  ")
            del self._written[i:]
            self._written.append((record, text))
            texts.append(text)
        del self._written[len(records) :]
        body = "[\n  " + ",\n  ".join(texts) + "\n]" if texts else "[]"
        atomic_write_bytes(self.path, body.encode())


class RunDirectory:
    """A folder holding one run: ``config.json``, ``metrics.csv``, ``checkpoints/``, ``figures/``, ``summary.json``.

    Args:
        root: parent folder of all runs (e.g. ``runs``).
        name: name of this run; a timestamp is appended unless ``exact_name`` is set.

    Keyword Args:
        exact_name: use ``root/name`` as it is (to resume a run).

    Examples:
        >>> import tempfile
        >>> run = RunDirectory(tempfile.mkdtemp(), "demo")
        >>> _ = run.write_config({"seed": 0})
        >>> run.log({"step": 1, "eval/return": -3.5})
        >>> run.log({"step": 2, "eval/return": -2.0})
        >>> (run.path / "metrics.csv").read_text().splitlines()
        ['step,eval/return', '1,-3.5', '2,-2.0']
    """

    def __init__(self, root: str | Path, name: str, *, exact_name: bool = False) -> None:
        root = Path(root)
        if exact_name:
            self.path = root / name
            self.path.mkdir(parents=True, exist_ok=True)
        else:
            root.mkdir(parents=True, exist_ok=True)
            base = root / f"{name}-{time.strftime('%Y%m%d-%H%M%S')}"
            self.path, suffix = base, 1
            while True:  # mkdir is atomic: of two processes asking for one name, one gets a suffix
                try:
                    self.path.mkdir()
                    break
                except FileExistsError:
                    self.path = base.with_name(f"{base.name}-{suffix}")
                    suffix += 1
        self.checkpoints = self.path / "checkpoints"
        self.figures = self.path / "figures"
        self._fields: dict[str, list[str] | None] = {}

    def _header(self, file: str) -> list[str] | None:
        if file not in self._fields:
            csv_path = self.path / file
            header = None
            if csv_path.exists():
                with open(csv_path, newline="") as f:
                    header = next(csv.reader(f), None)
            self._fields[file] = header
        return self._fields[file]

    def write_config(self, config: Any) -> Path:
        """Write a dataclass or mapping as ``config.json``."""
        return self.write_json("config.json", config)

    def write_json(self, name: str, payload: Any) -> Path:
        """Write ``payload`` as JSON to ``name`` inside the run directory."""
        return atomic_write_bytes(self.path / name, json.dumps(_jsonable(payload), indent=2).encode())

    def log(self, metrics: Mapping[str, float | int | str], *, file: str = "metrics.csv") -> None:
        """Append one row to the CSV ``file``; its first row fixes the columns, later rows may omit some."""
        row = {k: (v.item() if isinstance(v, torch.Tensor) else v) for k, v in metrics.items()}
        csv_path = self.path / file
        header = self._header(file)
        if header is None:
            header = self._fields[file] = list(row)
            buffer = io.StringIO()
            csv.writer(buffer).writerow(header)
            atomic_write_bytes(csv_path, buffer.getvalue().encode())
        unknown = set(row) - set(header)
        if unknown:
            raise ValueError(f"metrics has keys not in the CSV header of {file} {header}: {sorted(unknown)}")
        with open(csv_path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=header).writerow(row)

    def save_checkpoint(self, state: Mapping[str, Any], name: str = "last.pt") -> Path:
        """``torch.save`` a state dict atomically to ``checkpoints/name``, with its SHA-256 beside it.

        The previous checkpoint of that name, if it checks out, is kept as ``<name>.prev`` (with its hash)
        until the new one and its hash are written, so a crash at any point leaves one good checkpoint.
        """
        buffer = io.BytesIO()
        torch.save(dict(state), buffer)
        data = buffer.getvalue()
        path = self.checkpoints / name
        if path.exists() and _digest_file(path) == _read_digest(path):
            previous = path.with_name(f"{path.name}.prev")
            os.replace(_hash_path(path), _hash_path(previous))
            os.replace(path, previous)
        atomic_write_bytes(path, data)
        atomic_write_bytes(_hash_path(path), sha256_hex(data).encode())
        return path

    def load_checkpoint(self, name: str = "last.pt") -> dict[str, Any] | None:
        """The checkpoint saved under ``name``, or None if there is none.

        Raises:
            ValueError: naming the file, if it does not match the hash written with it or cannot be read,
                and saying which earlier checkpoint there is to fall back to.
        """
        path = self.checkpoints / name
        if not path.exists():
            return None
        expected = _read_digest(path)
        if expected is not None and _digest_file(path) != expected:
            raise ValueError(
                f"checkpoint {path} does not match its hash {_hash_path(path).name}: {self._fallback(name)}"
            )
        try:
            return torch.load(path, weights_only=False)
        except Exception as error:  # a truncated or foreign file: torch says it in its own words
            raise ValueError(
                f"checkpoint {path} cannot be read ({type(error).__name__}: {error}); {self._fallback(name)}"
            ) from error

    def _fallback(self, name: str) -> str:
        previous = self.checkpoints / f"{name}.prev"
        if previous.exists() and _digest_file(previous) == _read_digest(previous):
            return (
                f"the previous checkpoint {previous} checks out: move it (and {_hash_path(previous).name}) over "
                f"{name} to resume from it, or start a new run"
            )
        return "there is no earlier checkpoint to fall back to: start a new run"

    def figure_path(self, name: str) -> Path:
        """Where a figure called ``name`` goes (``figures/name``)."""
        self.figures.mkdir(exist_ok=True)
        return self.figures / name


def sha256_hex(data: bytes) -> str:
    """The SHA-256 of ``data`` as hex: what checkpoints (beside them) and zoo files (inside them) carry.

    Examples:
        >>> sha256_hex(b"")[:16]
        'e3b0c44298fc1c14'
    """
    return hashlib.sha256(data).hexdigest()


def _hash_path(path: Path) -> Path:
    return path.with_name(f"{path.name}.sha256")


def _digest_file(path: Path) -> str:
    return sha256_hex(path.read_bytes())


def _read_digest(path: Path) -> str | None:
    """The hash written beside ``path``, or None for a file saved before hashes were written."""
    hashed = _hash_path(path)
    return hashed.read_text().strip() if hashed.exists() else None


def read_json(path: str | Path) -> Any:
    """``json.loads`` of a run-directory file, failing with the file's path when it is missing or malformed.

    Examples:
        >>> import tempfile
        >>> p = Path(tempfile.mkdtemp()) / "config.json"
        >>> _ = p.write_text('{"seed": 0')  # cut short
        >>> try:
        ...     read_json(p)
        ... except ValueError as error:
        ...     print(str(error).split(" (")[0].endswith("config.json is not valid JSON"))
        True
    """
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path} does not exist") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ValueError(
            f"{path} is not valid JSON ({error}); it may have been cut short: restore it or start a new run"
        ) from None


def truncate_rows(path: str | Path, column: str, max_value: float) -> int:
    """Drop the rows of a CSV whose ``column`` exceeds ``max_value`` (e.g. rows logged after the checkpoint a
    run resumes from); returns how many were dropped. Rewrites the file atomically.

    Examples:
        >>> import tempfile
        >>> p = Path(tempfile.mkdtemp()) / "m.csv"
        >>> _ = p.write_text("iteration,x\\n1,a\\n2,b\\n3,c\\n")
        >>> truncate_rows(p, "iteration", 2), p.read_text().splitlines()
        (1, ['iteration,x', '1,a', '2,b'])
    """
    path = Path(path)
    if not path.exists():
        return 0
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return 0
    header, body = rows[0], rows[1:]
    if column not in header:
        raise ValueError(f"column {column!r} is not in the header of {path.name}: {header}")
    i = header.index(column)
    kept = [r for r in body if r[i] == "" or float(r[i]) <= max_value]
    buffer = io.StringIO()
    csv.writer(buffer).writerows([header, *kept])
    atomic_write_bytes(path, buffer.getvalue().encode())
    return len(body) - len(kept)
