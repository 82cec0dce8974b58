"""``python -m orchestrator.bench --echo ENDPOINT KEY TOKEN`` or ``--probe ENDPOINT KEYS SAMPLES
WARMUP BYTES``: the helper processes that section (a) (`orchestrator.bench.zenoh_ref`) starts to
measure raw Zenoh between processes. Not a command for people: ``python -m orchestrator bench``."""

from __future__ import annotations

import sys

from .hop import probe_main as hop_probe_main
from .zenoh_ref import echo_main, probe_main


def main(argv: list[str]) -> int:
    """Run the helper named by ``argv``; 2 with a usage line when it names none."""
    profile = "default"
    if len(argv) >= 2 and argv[-2] == "--profile":
        profile, argv = argv[-1], argv[:-2]
    if len(argv) == 4 and argv[0] == "--echo":
        return echo_main(argv[1], argv[2], argv[3], profile)
    if len(argv) == 6 and argv[0] == "--hop-probe":
        return hop_probe_main(argv[1], argv[2], int(argv[3]), int(argv[4]), int(argv[5]), profile)
    if len(argv) == 6 and argv[0] == "--probe":
        return probe_main(argv[1], argv[2], int(argv[3]), int(argv[4]), int(argv[5]))
    print("usage: python -m orchestrator.bench --echo ENDPOINT KEY TOKEN | "
          "--probe ENDPOINT KEYS SAMPLES WARMUP BYTES | --hop-probe ... [--profile NAME]  (helpers of `python -m orchestrator bench`)",
          file=sys.stderr)
    return 2


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
