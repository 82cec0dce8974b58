"""The digest of a log's content: what "the same log" means wherever two logs are compared.

SHA-256 over (topic, log time, publish time, payload) of every message in file order: chunking,
compression and metadata (wall times, versions) are left out, so two runs of the same scenario
and seed give the same digest over Zenoh and in-process, on any executor. The stored golden
digests (tests/golden_digests.json) are of this form.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

__all__ = ["content_digest"]


def content_digest(path: str | Path) -> str:
    """SHA-256 over (topic, log time, publish time, data) of every message, in file order."""
    from mcap.reader import make_reader

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for _, ch, m in make_reader(f).iter_messages():
            h.update(ch.topic.encode())
            h.update(m.log_time.to_bytes(8, "little"))
            h.update(m.publish_time.to_bytes(8, "little"))
            h.update(len(m.data).to_bytes(8, "little"))
            h.update(m.data)
    return h.hexdigest()
