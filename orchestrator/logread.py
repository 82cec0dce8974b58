"""Reading this tool's MCAP logs: tallies from the summary, or by a scan when there is none."""

from __future__ import annotations

import json
import sys
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any, Iterator

from mcap.exceptions import McapError
from mcap.reader import make_reader

from .errors import LogError
from .recorder import PROFILE


def _open(path: str | Path):
    p = Path(path)
    if not p.exists():
        raise LogError(f"{p}: no such file")
    if p.is_dir():
        raise LogError(f"{p}: is a directory; expected an MCAP file")
    with open(p, "rb") as f:
        magic = f.read(8)
    if magic != b"\x89MCAP0\r\n":
        raise LogError(f"{p}: not an MCAP file (bad magic bytes)")
    return open(p, "rb")


def metadata(path: str | Path) -> dict[str, Any]:
    """Every metadata record of the log, its JSON decoded (via the summary when there is one)."""
    with _open(path) as f:
        try:
            reader = make_reader(f)
            header = reader.get_header()
            if header.profile != PROFILE:
                raise LogError(f"{path}: an MCAP log of another tool (profile {header.profile!r}; "
                               f"expected {PROFILE!r})")
            out = {}
            for m in reader.iter_metadata():
                out[m.name] = json.loads(m.metadata["json"]) if "json" in m.metadata else dict(m.metadata)
            return out
        except (McapError, EOFError, ValueError, KeyError) as exc:
            raise LogError(f"{path}: cannot read the MCAP metadata: {exc}") from None


def has_summary(path: str | Path) -> bool:
    with _open(path) as f:
        try:
            return make_reader(f).get_summary() is not None
        except (McapError, EOFError, ValueError):
            return False


def iter_records(path: str | Path, topics: list[str] | None = None) -> Iterator[tuple[str, int, dict]]:
    """(topic, log_time, decoded JSON) in log-time order; works on files without a summary."""
    with _open(path) as f:
        try:
            reader = make_reader(f)
            for _schema, channel, message in reader.iter_messages(topics=topics, log_time_order=True):
                yield channel.topic, message.log_time, json.loads(message.data)
        except (McapError, EOFError, ValueError) as exc:
            raise LogError(f"{path}: cannot read the MCAP messages: {exc}") from None


def tallies(path: str | Path) -> dict[str, Any]:
    """The counts of a run: from the ``tallies`` metadata the recorder writes when it finishes,
    or, for a file that was never finished, by scanning every message (with a warning)."""
    meta: dict[str, Any] = {}
    try:
        meta = metadata(path)
    except LogError:
        if has_summary(path):
            raise
    if "tallies" in meta:
        return meta["tallies"]
    print(f"warning: {path} has no summary (an interrupted run?); counting by a full scan",
          file=sys.stderr)
    return scan_tallies(path)


def scan_tallies(path: str | Path) -> dict[str, Any]:
    """Counts by reading every event and message record (the fallback of `tallies`)."""
    triggers: dict[int, Counter] = defaultdict(Counter)
    sent: dict[int, Counter] = defaultdict(Counter)
    recv: dict[int, Counter] = defaultdict(Counter)
    bsent: Counter = Counter()
    brecv: Counter = Counter()
    agents: set[int] = set()
    times: dict[int, list[int]] = defaultdict(list)
    strategy = None
    for topic, _t, rec in iter_records(path):
        if topic.endswith("/event"):
            a = rec["agent"]
            agents.add(a)
            times[a].append(rec["t_ns"])
            if rec["condition"] != "init":
                triggers[a][rec["condition"]] += 1
        elif topic.endswith("/message"):
            s, d = rec["sender"], rec["receiver"]
            agents.update((s, d))
            sent[s][rec["kind"]] += 1
            recv[d][rec["kind"]] += 1
            bsent[s] += rec["bytes"]
            brecv[d] += rec["bytes"]
    rows = []
    for a in sorted(agents):
        ts = sorted(times[a])
        gaps = [b - c for c, b in zip(ts, ts[1:])]
        rows.append({
            "id": a,
            "triggers": {"total": sum(triggers[a].values()), "by_condition": dict(sorted(triggers[a].items()))},
            "messages": {"sent": sum(sent[a].values()), "received": sum(recv[a].values()),
                         "bytes_sent": bsent[a], "bytes_received": brecv[a],
                         "sent_by_kind": dict(sorted(sent[a].items())),
                         "received_by_kind": dict(sorted(recv[a].items()))},
            "inter_event": {"mean_s": (sum(gaps) / len(gaps) / 1e9) if gaps else None,
                            "min_s": (min(gaps) / 1e9) if gaps else None},
        })
    return {"strategy": strategy, "agents": rows, "scanned": True,
            "totals": {"triggers": sum(r["triggers"]["total"] for r in rows),
                       "messages": sum(r["messages"]["sent"] for r in rows),
                       "bytes": sum(r["messages"]["bytes_sent"] for r in rows)}}
