"""Campaigns: a sweep that keeps its finished cells in a directory and, run again, runs only the
missing ones (``sweep --campaign DIR``).

A campaign directory holds the cells' logs (``logs/<scenario>_<rule>_seed<N>[_<param>-<v>...]_
<key>.mcap``) and one table of the cells recorded (``cells.jsonl``): one JSON line per cell,
appended and flushed to disk (fsync) the moment the cell finishes, so an interrupted sweep (Ctrl-C,
a crash, a lost scheduler) keeps every cell finished before it; a line cut short by a crash is
ignored. A failed cell is recorded too (``status: failed``, its error) and runs again next time.

Each cell is keyed by `cell_key`, a SHA-256 over what decides its numbers: the scenario as
resolved for the cell (`Scenario.to_dict` after the sweep's values, seed and rule are set; its
``description`` left out, since it changes nothing), the rule, the swept values, the seed, the
transport, and `number_versions` (this tool's version, numpy's, scipy's and the OpenBLAS kernel:
the last bit of a run's numbers depends on them, see `orchestrator.versions`). Python's, Zenoh's,
mcap's and msgpack's versions are left out: they change no number. The tool's version is its
package version, not its commit: a change to the model that keeps the version needs a new
campaign directory. A cell counts as finished when its last line says ``done`` and its log is
there, finished (an intact summary) and of the size recorded; otherwise it runs again.

`load_sweep` reads a campaign back as a pandas DataFrame, one row per finished cell.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import fields
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from ..errors import OrchestratorError, ScenarioError
from .plan import Cell
from .results import SweepRow

#: The table of the cells recorded, in the campaign directory.
TABLE = "cells.jsonl"
#: The cells' logs, under the campaign directory.
LOGS = "logs"
#: Held (flock) while a sweep uses the campaign: two sweeps at once would run the same cells.
LOCK = ".lock"
#: Characters of the key in a log's name (the table holds the whole key).
KEY_IN_NAME = 12


def number_versions() -> dict[str, Any]:
    """The versions that can change a run's numbers: formation-cosim, numpy, scipy, and the
    OpenBLAS kernel of each (`orchestrator.versions.run_versions`)."""
    from ..versions import run_versions

    v = run_versions()
    return {"formation-cosim": v.get("formation-cosim"), "numpy": v.get("numpy"),
            "scipy": v.get("scipy"), "blas": v.get("blas") or {}}


def cell_content(cell: Cell, versions: dict[str, Any]) -> dict[str, Any]:
    """What `cell_key` hashes (see the module's docstring)."""
    scenario = dict(cell.scenario.to_dict())
    scenario.pop("description", None)
    return {"scenario": scenario, "rule": cell.rule, "params": dict(cell.params),
            "seed": cell.seed, "transport": cell.transport, "versions": versions}


def cell_key(cell: Cell, versions: dict[str, Any] | None = None) -> str:
    """The cell's key: the SHA-256 (hex) of `cell_content` as canonical JSON (keys sorted)."""
    content = cell_content(cell, number_versions() if versions is None else versions)
    text = json.dumps(content, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()


def read_table(root: Path) -> dict[str, dict]:
    """The last line recorded for each key in ``root``'s table (none: {}); lines that are not
    JSON objects with a key (one cut short by a crash) are skipped."""
    path = root / TABLE
    out: dict[str, dict] = {}
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        return out
    for line in text.splitlines():
        try:
            entry = json.loads(line)
        except ValueError:
            continue
        if isinstance(entry, dict) and isinstance(entry.get("key"), str):
            out[entry["key"]] = entry
    return out


def log_intact(path: Path, size: int | None) -> bool:
    """Whether ``path`` is a finished, undamaged log of this tool of ``size`` bytes."""
    from ..errors import LogError
    from ..log import open_log

    try:
        if size is not None and path.stat().st_size != size:
            return False
        log = open_log(path)
    except (OSError, LogError):
        return False
    return log.finished and log.damage is None


class Campaign:
    """An open campaign directory (created if absent), held by this sweep until `close`.

    Raises `ScenarioError` naming ``--campaign`` when ``root`` is a file or another sweep holds
    it."""

    def __init__(self, root: str | Path) -> None:
        import fcntl

        self.root = Path(root)
        if self.root.exists() and not self.root.is_dir():
            raise ScenarioError([("--campaign", str(self.root),
                                  "expected a directory (or a path to create one), not a file")],
                                "--campaign")
        (self.root / LOGS).mkdir(parents=True, exist_ok=True)
        self._lock = open(self.root / LOCK, "a")
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._lock.close()
            raise ScenarioError([("--campaign", str(self.root),
                                  "expected a campaign no other sweep is running (it is held)")],
                                "--campaign") from None
        self.versions = number_versions()
        self.entries = read_table(self.root)

    def close(self) -> None:
        """Let another sweep use the campaign."""
        if not self._lock.closed:
            self._lock.close()

    def __enter__(self) -> Campaign:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- cells
    def key(self, cell: Cell) -> str:
        """`cell_key` with this campaign's versions."""
        return cell_key(cell, self.versions)

    def log_path(self, cell: Cell, key: str) -> Path:
        """Where the campaign keeps the log of ``cell``: its sweep name with the key's start."""
        return self.root / LOGS / f"{cell.path.stem}_{key[:KEY_IN_NAME]}{cell.path.suffix}"

    def finished_row(self, key: str) -> SweepRow | None:
        """The row of cell ``key`` if it finished (recorded ``done``, its log intact), else None."""
        e = self.entries.get(key)
        if not e or e.get("status") != "done" or not isinstance(e.get("row"), dict):
            return None
        log = self.root / e["log"]
        if not log_intact(log, e.get("log_bytes")):
            return None
        return row_of(e["row"], log)

    def record(self, key: str, cell: Cell, horizon: float, scenario: str,
               row: SweepRow | None = None, error: str | None = None) -> dict:
        """Append the line of a finished (``row``) or failed (``error``) cell, on disk at return."""
        if row is not None:
            log = Path(row.log)
        else:  # the failed run's log, where the executor kept it
            from .execute import failed_path

            kept = [failed_path(cell.path), failed_path(cell.path, True)]
            log = next((p for p in kept if p.exists()), Path(cell.path))
        rel = os.path.relpath(log, self.root)
        body = None
        if row is not None:
            body = row.to_json()
            body["log"] = rel
        entry = {"key": key, "status": "done" if row is not None else "failed",
                 "scenario": scenario, "horizon": horizon, "transport": cell.transport,
                 "rule": cell.rule, "seed": cell.seed, "params": dict(cell.params), "log": rel,
                 # a log not here (an executor that did not bring it back) runs again next time
                 "log_bytes": log.stat().st_size if row is not None and log.exists() else None,
                 "error": error, "versions": self.versions, "row": body,
                 "recorded_at": datetime.now(timezone.utc).isoformat(timespec="seconds")}
        # in the row's own key order: a row read back prints as the run's (conditions in order)
        append_line(self.root / TABLE, json.dumps(entry, allow_nan=True))
        self.entries[key] = entry
        return entry


def append_line(path: Path, line: str) -> None:
    """Append ``line`` to ``path`` in one write and fsync it (after a newline if a crash left the
    last line cut short)."""
    data = (line + "\n").encode()
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        size = os.fstat(fd).st_size
        if size:
            with open(path, "rb") as f:
                f.seek(size - 1)
                if f.read(1) != b"\n":
                    data = b"\n" + data
        os.write(fd, data)
        os.fsync(fd)
    finally:
        os.close(fd)
    if size == 0:  # a new file: its directory entry on disk too
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


def row_of(data: dict, log: Path) -> SweepRow:
    """The `SweepRow` a table line holds, its log at ``log``."""
    names = {f.name for f in fields(SweepRow)}
    return SweepRow(**{**{k: v for k, v in data.items() if k in names}, "log": str(log)})


def load_sweep(root: str | Path, *, failed: bool = False) -> Any:
    """A campaign (``sweep --campaign DIR``) as a pandas DataFrame: one row per finished cell,
    in the order they finished, with every metric of the sweep's table (the fields of `SweepRow`:
    ``messages``, ``events``, ``settling_5pct_D0``, ``D_final``, ``violations_13``, ...; events
    by condition as ``events_<condition>``), each swept value as a column of its name (e.g.
    ``network.delay``), ``scenario``, ``horizon``, ``transport``, ``key``, ``status``, and
    ``log`` (the log's absolute path). ``failed``: also the cells whose last run failed
    (``status`` ``failed``, their ``error``; metrics missing).

    Raises `OrchestratorError` when pandas is not installed, or ``root`` holds no campaign.
    """
    try:
        import pandas as pd
    except ImportError:
        raise OrchestratorError("load_sweep needs pandas, an optional extra: pip install "
                                "'formation-cosim[pandas]' (or pip install pandas)") from None
    root = Path(root)
    if not (root / TABLE).is_file():
        raise OrchestratorError(f"{root}: not a campaign (no {TABLE}); expected the DIR of a "
                                "`sweep --campaign DIR`")
    records = []
    for key, e in read_table(root).items():
        if e.get("status") != "done" and not (failed and e.get("status") == "failed"):
            continue
        rec: dict[str, Any] = {"key": key, "status": e.get("status"), "scenario": e.get("scenario"),
                               "horizon": e.get("horizon"), "transport": e.get("transport"),
                               "rule": e.get("rule"), "seed": e.get("seed")}
        rec.update(e.get("params") or {})
        row = e.get("row") or {}
        for name in (f.name for f in fields(SweepRow)):  # in the row's order
            if name in ("rule", "seed", "params", "log") or name not in row:
                continue
            if name == "by_condition":
                rec.update({f"events_{c}": k for c, k in sorted((row[name] or {}).items())})
            else:
                rec[name] = row[name]
        rec["log"] = str((root / e["log"]).resolve()) if e.get("log") else None
        rec["error"] = e.get("error")
        records.append(rec)
    return pd.DataFrame.from_records(records)
