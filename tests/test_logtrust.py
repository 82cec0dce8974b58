"""Logs are checked on every read: damaged, truncated, unfinished and interrupted logs.

A damaged or truncated log gives one line naming the file and where it is damaged, exit 2, in
every command that reads logs (``count`` may answer from an intact summary and says so); no
record naming an agent or a condition the run does not have ever comes out; a log whose
orchestrator was SIGKILLed is read up to its last chunk and labelled unfinished; a run that did
not complete is labelled ``incomplete: stopped at X s of Y s (...)``.
"""

from __future__ import annotations

import _thread
import json
import random
import re
import shutil
import signal
import struct
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import pytest
from mcap.reader import make_reader

from agent.records import NS, EventRecord, MessageRecord
from orchestrator import cli, plot, simulation
from orchestrator.errors import LogError, RunError
from orchestrator.log import (Log, Recorder, completion, completion_label, has_summary, metadata,
                              open_log, tallies)
from orchestrator.log.writer import FLUSH_S

from procs import children

ROOT = Path(__file__).resolve().parent.parent
N = 8
CONDITIONS = {"55", "58"}
#: The small log: ST on the paper scenario for 1 ms (435 triggers, 1966 messages, ~117 kB).
SMALL_HORIZON = 0.001


# ---------------------------------------------------------------------- helpers
def make_small_log(sc, dz, path: Path, horizon: float = SMALL_HORIZON, rule: str = "st",
                   swarm=None) -> simulation.RunResult:
    """A short in-process run of ``rule`` recorded to ``path`` (the fixture of this module)."""
    sc = sc.with_overrides(horizon=horizon)
    swarm = swarm or simulation.make_swarm("inprocess", sc.n_agents)
    return simulation.run(sc, dz, rule, swarm, simulation.RunOptions(path=path, progress=False))


def _main(capsys, *argv) -> tuple[int, str, str]:
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def _error_line(err: str) -> str:
    """The one error line of a failed command (warnings aside); asserts there is exactly one."""
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if not ln.startswith("warning:")]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0]


def _records_layout(data: bytes) -> list[tuple[int, int, int]]:
    """(offset, opcode, record length) of every record of an MCAP file, from its framing."""
    out, off = [], 8
    while off + 9 <= len(data) - 8:
        op, length = struct.unpack_from("<BQ", data, off)
        out.append((off, op, 9 + length))
        off += 9 + length
    return out


def _summary_cut(data: bytes) -> bytes:
    """The file without its DataEnd, summary and footer (as if killed just before `finish`)."""
    _op, _len, summary_start = struct.unpack("<BQQ", data[-8 - 29:-8 - 12])
    return data[:summary_start - 13]


@pytest.fixture(scope="module", autouse=True)
def _parser_once():
    """The CLI's parser, built once for the module (building it is half of what a command costs
    on a small log); `cli.main` is otherwise what the command line runs."""
    parser = cli._parser()
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(cli, "_parser", lambda: parser)
        yield


@pytest.fixture(scope="module")
def small(paper, tmp_path_factory) -> Log:
    """The small log, one chunk whatever the machine's load (no flush by wall time meanwhile)."""
    from orchestrator.log import writer

    sc, dz = paper
    path = tmp_path_factory.mktemp("trust") / "small_st.mcap"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(writer, "FLUSH_S", 3600.0)
        make_small_log(sc, dz, path)
    assert len(_chunk_offsets(path)) == 1
    return open_log(path)


@pytest.fixture(scope="module")
def small_tallies(small) -> dict:
    return tallies(small)


def _chunk_offsets(path: Path) -> list[tuple[int, int]]:
    with open(path, "rb") as f:
        s = make_reader(f).get_summary()
    return [(c.chunk_start_offset, c.chunk_start_offset + c.chunk_length) for c in s.chunk_indexes]


#: Every command that reads a log, with how it is called ({} the log, {good} an intact one).
COMMANDS = [("count", "{} --json"), ("count", "{}"), ("replay", "{}"), ("replay", "{} --check"),
            ("compare", "{good} {} --json"), ("compare", "{} {good}"), ("plot", "{} -o {out}")]


def _damaged_copy(small: Log, tmp_path: Path, name: str, edit) -> tuple[Path, bytes]:
    data = bytearray(small.path.read_bytes())
    edit(data)
    p = tmp_path / name
    p.write_bytes(bytes(data))
    return p, bytes(data)


# ---------------------------------------------------------------------- the reproductions
@pytest.mark.parametrize("damage", ["4096 zero bytes at a third", "one byte flipped at the middle"])
def test_a_damaged_chunk_is_named_by_every_command(small, small_tallies, capsys, tmp_path, damage):
    """Each command: one line naming the file and the damaged chunk, exit 2; ``count`` answers
    from the summary instead, with the damage said on stderr and in its JSON."""
    size = small.size

    def edit(data: bytearray) -> None:
        if damage.startswith("4096"):
            data[size // 3:size // 3 + 4096] = bytes(4096)
        else:
            data[size // 2] ^= 0xFF

    bad, _ = _damaged_copy(small, tmp_path, "bad.mcap", edit)
    where = size // 3 if damage.startswith("4096") else size // 2
    (chunk_start, chunk_end), = _chunk_offsets(small.path)
    assert chunk_start <= where < chunk_end          # the damage is in the log's one chunk
    for command, args in COMMANDS:
        argv = [command] + args.format(bad, good=small.path, out=tmp_path / "fig").split()
        rc, out, err = _main(capsys, *argv)
        if command == "count":
            assert rc == 0, (argv, err)
            assert "Traceback" not in err
            warning, = [ln for ln in err.splitlines() if ln.startswith("warning:")]
            assert str(bad) in warning and f"the chunk at byte {chunk_start}" in warning
            assert "read through the intact summary" in warning
            if "--json" in argv:
                t = json.loads(out)
                assert f"the chunk at byte {chunk_start}" in t["damage"]
                assert t["agents"] == small_tallies["agents"] and t["totals"] == small_tallies["totals"]
                assert t["completed"] is True and t["virtual_time_reached_s"] == SMALL_HORIZON
            else:
                assert f"totals: {small_tallies['totals']['triggers']} triggers" in out
                assert "the data section is damaged" in out
            continue
        assert rc == 2, (argv, out, err)
        line = _error_line(err)
        assert str(bad) in line and f"damaged MCAP file: the chunk at byte {chunk_start}" in line, line
        assert "agent_" not in out    # no record of the damaged log was printed
    with pytest.raises(LogError, match=rf"the chunk at byte {chunk_start}"):
        plot.load(bad)
    with pytest.raises(LogError, match=rf"the chunk at byte {chunk_start}"):
        list(open_log(bad).typed_records())


def test_a_damaged_tallies_record_makes_count_fail_too(small, capsys, tmp_path):
    """With the 'tallies' metadata itself damaged, the summary cannot stand in: exit 2, naming it."""
    data = small.path.read_bytes()
    with open(small.path, "rb") as f:
        index = {m.name: m for m in make_reader(f).get_summary().metadata_indexes}
    off = index["tallies"].offset
    bad, _ = _damaged_copy(small, tmp_path, "tallies.mcap", lambda d: d.__setitem__(
        off + 40, d[off + 40] ^ 0x04))
    assert bad.read_bytes() != data
    for argv in (["count", bad, "--json"], ["count", bad], ["compare", small.path, bad]):
        rc, out, err = _main(capsys, *argv)
        assert rc == 2 and out == ""
        line = _error_line(err)
        assert f"the metadata record 'tallies' at byte {off} fails its checksum" in line, line


def test_a_damaged_summary_is_an_error_everywhere(small, capsys, tmp_path):
    data = small.path.read_bytes()
    _op, _len, start = struct.unpack("<BQQ", data[-8 - 29:-8 - 12])
    bad, _ = _damaged_copy(small, tmp_path, "summary.mcap", lambda d: d.__setitem__(
        start + 100, d[start + 100] ^ 0x01))
    for command, args in COMMANDS:
        argv = [command] + args.format(bad, good=small.path, out=tmp_path / "fig").split()
        rc, out, err = _main(capsys, *argv)
        assert rc == 2, argv
        assert f"{bad}: damaged MCAP file: the summary section (bytes {start}-" in _error_line(err)


def test_cut_files(small, small_tallies, capsys, tmp_path):
    """Cut inside a record: truncated, exit 2, naming the record; cut at a record boundary (a
    run killed between two chunks): read up to there and labelled unfinished."""
    data = small.path.read_bytes()
    layout = _records_layout(data)
    chunk = next(r for r in layout if r[1] == 0x06)
    inside = tmp_path / "inside.mcap"
    inside.write_bytes(data[:chunk[0] + chunk[2] // 2])
    rc, out, err = _main(capsys, "count", inside, "--json")
    assert rc == 2 and out == ""
    assert (f"{inside}: truncated MCAP file: the chunk record at byte {chunk[0]} runs past the end "
            f"of the file ({chunk[0] + chunk[2] // 2} bytes)") in _error_line(err)
    before = tmp_path / "before_chunk.mcap"   # only the opening metadata reached the file
    before.write_bytes(data[:chunk[0]])
    rc, out, err = _main(capsys, "count", before, "--json")
    assert rc == 0 and "no summary" in err
    t = json.loads(out)
    assert t["rule"] == "st" and t["totals"] == {"triggers": 0, "messages": 0, "bytes": 0}
    assert t["completed"] is False and t["virtual_time_reached_s"] == 0.0
    after = tmp_path / "after_chunk.mcap"     # the chunk and its message indexes
    after.write_bytes(_summary_cut(data))
    rc, out, err = _main(capsys, "count", after, "--json")
    assert rc == 0
    t = json.loads(out)
    assert t["agents"] == small_tallies["agents"] and t["totals"] == small_tallies["totals"]
    assert t["incomplete"] == (f"incomplete: stopped at {SMALL_HORIZON:g} s of {SMALL_HORIZON:g} s "
                               "(unfinished log (no summary))")
    rc, out, err = _main(capsys, "count", after)
    assert rc == 0 and out.rstrip().endswith("(unfinished log (no summary))")


# ---------------------------------------------------------------------- records checked
def _rewrite(src: Log, dst: Path, extra) -> Path:
    """A log with the metadata of ``src``, its first 50 records and the records ``extra``,
    written by a Recorder (valid CRCs everywhere): what a writer with a bug could produce."""
    meta = src.metadata()
    rec = Recorder(dst, N, {k: meta[k] for k in ("scenario", "design", "run")})
    write = {"EventRecord": rec.event, "MessageRecord": rec.message, "StateRecord": rec.state,
             "FormationRecord": rec.formation, "ErrorRecord": rec.error}
    first = [r for _, r in zip(range(50), src.typed_records())]
    for r in first + list(extra):
        write[type(r).__name__](r)
    rec.finish({k: meta[k] for k in ("tallies", "run_info")})
    return dst


@pytest.mark.parametrize("bad, why", [
    (MessageRecord(500_000, 3, 9, "query", 40), "receiver = 9; the run has agents 1..8"),
    (MessageRecord(500_000, 3, 3, "query", 40), "agent 3 sends to itself"),
    (MessageRecord(500_000, 3, 2, "gossip", 40), "kind = 'gossip'"),
    (EventRecord(500_000, 4, "99", 1.0, 0.5, 0.1), "condition = '99'; the rule's conditions are 55, 58, init"),
    (EventRecord(500_000, 4, "55", -1.0, 0.5, 0.1), "p_norm = -1.0"),
    (EventRecord(int(2 * SMALL_HORIZON * NS), 4, "55", 1.0, 0.5, 0.1),
     "t_ns = 2000000 is outside the run's horizon [0, 1000000]"),
])
def test_a_record_the_run_cannot_have_is_refused(small, capsys, tmp_path, bad, why):
    path = _rewrite(small, tmp_path / "edited.mcap", [bad])
    for argv in (["replay", path], ["replay", path, "--check"], ["compare", small.path, path]):
        rc, out, err = _main(capsys, *argv)
        assert rc == 2, argv
        line = _error_line(err)
        assert f"{path}: the record on /agent_" in line and f"at {bad.t_ns} ns" in line
        assert f"is not a record of this run: {why}" in line, line
    # count would answer from the run's tallies, which the channel statistics contradict: it scans
    rc, out, err = _main(capsys, "count", path, "--json")
    assert rc == 2 and why in _error_line(err)
    with pytest.raises(LogError, match=re.escape(why)):
        plot.load(path)


# ---------------------------------------------------------------------- fuzz
def _corruptions(data: bytes, rng: random.Random, n: int):
    """``n`` damaged copies of ``data``: (kind, bytes). Record boundaries come up now and then
    (they are what a hard kill leaves, so they must read as unfinished logs)."""
    size = len(data)
    bounds = [off for off, _op, _ln in _records_layout(data)]
    for _ in range(n):
        b = bytearray(data)
        kind = rng.choices(["flip", "zero", "random", "truncate", "boundary"], [40, 25, 15, 18, 2])[0]
        if kind == "flip":
            for _ in range(rng.randint(1, 4)):
                b[rng.randrange(size)] ^= rng.randint(1, 255)
        elif kind == "zero":
            at, length = rng.randrange(size), rng.randint(1, 4096)
            b[at:at + length] = bytes(len(b[at:at + length]))
        elif kind == "random":
            at, length = rng.randrange(size), rng.randint(1, 64)
            b[at:at + length] = bytes(rng.randrange(256) for _ in range(len(b[at:at + length])))
        elif kind == "truncate":
            b = b[:rng.randrange(size)]
        else:
            b = b[:rng.choice(bounds)]
        if bytes(b) != data:
            yield kind, bytes(b)


def _agents_ok(ids) -> bool:
    return all(type(i) is int and 1 <= i <= N for i in ids)


def _check_output(command: list[str], out: str, good: dict) -> None:
    """What a command printed from a damaged log it accepted: only agents 1..8, only the rule's
    conditions, never more than the intact log holds."""
    if command[0] == "count" and "--json" in command:
        t = json.loads(out)
        assert _agents_ok(a["id"] for a in t["agents"])
        for a in t["agents"]:
            assert set(a["triggers"]["by_condition"]) <= CONDITIONS
        by_id = {a["id"]: a for a in good["agents"]}
        if t["damage"]:  # from the summary: the run's own tallies
            assert t["agents"] == good["agents"]
        for a in t["agents"]:
            assert a["triggers"]["total"] <= by_id[a["id"]]["triggers"]["total"]
            assert a["messages"]["sent"] <= by_id[a["id"]]["messages"]["sent"]
    elif command[0] == "count":
        head = next(ln for ln in out.splitlines() if ln.startswith("agent "))
        assert head.split()[1:] == [str(i) for i in range(1, N + 1)] + ["total"]
    elif command[0] == "replay" and "--check" not in command:
        for ln in out.splitlines()[1:]:
            cols = ln.split()
            who = [int(x) for x in cols[1].split("->")] if cols[1] != "-" else []
            assert _agents_ok(who) and cols[2] in ("query", "reply", "event"), ln
            if cols[2] == "event" and cols[3] == "trigger":
                assert cols[4].strip("()") in CONDITIONS, ln
    elif command[0] == "replay":
        assert "reproduces all" in out
    elif command[0] == "compare":
        c = json.loads(out)
        assert _agents_ok(a["id"] for a in c["agents"])


def test_fuzz_no_traceback_no_bogus_record(small, small_tallies, capsys, tmp_path, record_property):
    """Random damage (seeded) to the small log and to its summary-less cut: every command on
    each copy exits 0 or 2 with a checked output, never a traceback or an impossible record."""
    rng = random.Random(20261212)
    data = small.path.read_bytes()
    cases = list(_corruptions(data, rng, 240)) + [
        (f"unfinished {k}", c) for k, c in _corruptions(_summary_cut(data), rng, 64)]
    commands = [["count", "{} --json"], ["replay", "{}"], ["replay", "{} --check"],
                ["compare", "{good} {} --json"]]
    p = tmp_path / "fuzzed.mcap"
    outcomes: Counter = Counter()
    t0 = time.monotonic()
    for k, (kind, blob) in enumerate(cases):
        p.write_bytes(blob)
        for command, args in commands + ([["count", "{}"]] if k % 4 == 0 else []):
            argv = [command] + args.format(p, good=small.path).split()
            try:
                rc, out, err = _main(capsys, *argv)
            except BaseException as exc:  # a traceback of the CLI
                raise AssertionError(f"{kind}: {argv}: {type(exc).__name__}: {exc}") from exc
            assert rc in (0, 2), (kind, argv, rc, out[-300:], err[-300:])
            outcomes[(argv[0] + (" --check" if "--check" in argv else ""), rc)] += 1
            if rc == 2:  # one line naming the file; not a record printed
                assert str(p) in _error_line(err)
                assert out.splitlines()[1:] == [] if argv[0] == "replay" else out == ""
            else:
                assert "Traceback" not in err
                _check_output(argv, out, small_tallies)
        try:
            rd = plot.load(p)
        except LogError:
            outcomes[("plot.load", "LogError")] += 1
        else:
            outcomes[("plot.load", "ok")] += 1
            assert rd.n == N and sorted(rd.events) == list(range(1, N + 1))
            assert {c for _, cs in rd.events.values() for c in cs} <= CONDITIONS | {"init"}
    took = time.monotonic() - t0
    runs = sum(outcomes.values())
    summary = (f"fuzz: {len(cases)} corruptions, {runs} command runs (count --json, replay, "
               f"replay --check, compare --json, plot.load on each, count on some) in {took:.1f} s, "
               f"tracebacks 0; outcomes {dict(sorted(outcomes.items(), key=str))}")
    print(summary)
    record_property("fuzz", summary)
    assert len(cases) >= 300
    assert runs >= len(cases) * (len(commands) + 1)
    # most damage is found (exit 2); a cut at a record boundary is an unfinished log (exit 0)
    assert outcomes[("replay", 2)] > 0.8 * len(cases) and outcomes[("count", 0)] > 0


# ---------------------------------------------------------------------- bounded loss
def test_recorder_flushes_within_a_second(tmp_path):
    """Records older than FLUSH_S are in the file even if the process dies now (a copy of the
    file, taken while the recorder runs, reads as an unfinished log holding them)."""
    path = tmp_path / "live.mcap"
    rec = Recorder(path, 2, {"run": {"rule": "st", "conditions": ["55", "58"]}})
    try:
        copy = tmp_path / "at_start.mcap"
        shutil.copyfile(path, copy)   # the opening metadata are there before any record
        assert metadata(copy)["run"]["rule"] == "st"
        for k in range(100):
            rec.message(MessageRecord(k * 1000, 1, 2, "query", 15))
        time.sleep(FLUSH_S + 0.6)
        shutil.copyfile(path, copy)
        got = list(open_log(copy).typed_records())
        assert got == [MessageRecord(k * 1000, 1, 2, "query", 15) for k in range(100)]
        assert completion(copy).label == ("incomplete: stopped at 9.9e-05 s of ? s "
                                                  "(unfinished log (no summary))")
    finally:
        rec.finish()
    assert has_summary(path)


def test_an_interrupt_while_recording_leaves_an_intact_log(tmp_path):
    """KeyboardInterrupt lands wherever the main thread is; the writer thread is never stopped
    in the middle of a chunk, so the finished log reads back whole (all records put before it)."""
    import signal

    # interrupt_main does nothing unless SIGINT has Python's own handler: make sure it has
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    path = tmp_path / "interrupted.mcap"
    rec = Recorder(path, 8, {"run": {"rule": "et", "conditions": ["13", "14"]}})
    k = 0
    timer = None
    try:
        with pytest.raises(KeyboardInterrupt):
            while k < 10_000_000:
                rec.message(MessageRecord(k, 1 + k % 8, 1 + (k + 1) % 8, "publication", 45))
                k += 1
                if k == 20_000:     # armed by the count, not the clock: a loaded machine is slower
                    timer = threading.Timer(0.05, _thread.interrupt_main)
                    timer.start()
    finally:
        if timer is not None:
            timer.cancel()
            timer.join()
        signal.signal(signal.SIGINT, previous)
    rec.finish()
    n = sum(1 for _ in open_log(path).checked_records())
    assert n in (k, k + 1) and n > 10_000   # the one interrupted may have gone in whole


def test_sigkilled_run_is_read_up_to_its_last_chunk(tmp_path, capsys):
    """`run` SIGKILLed after ~2.5 s of wall time (a 3 s horizon: it would run for ~10 s): the
    file has the rule and every chunk up to about a second before the kill; `count` gives the
    run so far, consistent with the records, labelled unfinished."""
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "orchestrator", "run", "--transport", "inprocess",
                             "--rule", "st", "--horizon", "3", "--out", str(tmp_path), "--no-progress",
                             "-q"], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    log = tmp_path / "paper_st_seed0.mcap"
    try:
        while not log.exists() and proc.poll() is None and time.monotonic() - t0 < 30:
            time.sleep(0.02)
        opened = time.monotonic()
        # at least one flush after the first records, and ~2.5 s from the start
        time.sleep(max(2.5 - (opened - t0), FLUSH_S + 0.5))
        assert proc.poll() is None, proc.stderr.read()
        assert children(proc.pid) == []          # in-process: no child to leave behind
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    assert not has_summary(log)
    rc, out, err = _main(capsys, "count", log, "--json")
    assert rc == 0 and "no summary" in err
    t = json.loads(out)
    assert t["rule"] == "st" and t["conditions"] == ["55", "58"] and t["horizon"] == 3.0
    assert t["totals"]["triggers"] > 0 and t["totals"]["messages"] > 0
    assert t["completed"] is False
    reached = t["virtual_time_reached_s"]
    assert 0 < reached < 3.0
    assert t["incomplete"] == f"incomplete: stopped at {reached:.6g} s of 3 s (unfinished log (no summary))"
    # the records: every time <= the last recorded; the counts are what a replay of them gives
    records = list(open_log(log).records())
    assert max(tp for _, tp, _ in records) == round(reached * NS)
    rc, out, err = _main(capsys, "replay", log)
    assert rc == 0 and err.strip().endswith("(unfinished log (no summary))")
    rows = [ln.split() for ln in out.splitlines()[1:]]
    assert all(float(r[0]) <= reached + 1e-12 for r in rows)
    events = Counter(int(r[1]) for r in rows if r[2] == "event")
    triggers = Counter((int(r[1]), r[4].strip("()")) for r in rows if r[2] == "event" and r[3] == "trigger")
    sent = Counter((int(r[1].split("->")[0]), r[2]) for r in rows if r[2] in ("query", "reply"))
    for a in t["agents"]:
        i = a["id"]
        assert events[i] == a["triggers"]["total"] + 1            # + the initial sample
        assert {c: triggers[i, c] for c in ("55", "58")} == a["triggers"]["by_condition"]
        assert {k: sent[i, k] for k in a["messages"]["sent_by_kind"]} == a["messages"]["sent_by_kind"]
    assert sum(events.values()) == t["totals"]["triggers"] + N
    rd = plot.load(log)                                            # the figures' loader reads it
    assert rd.n == N and sum(len(ts) for ts, _ in rd.events.values()) == sum(events.values())
    assert completion_label(log) == t["incomplete"]


# ---------------------------------------------------------------------- partial runs labelled
class _StopAt:
    """A swarm that raises ``exc`` at its ``k``-th command (a run disturbed at a known point)."""

    def __init__(self, swarm, k: int, exc: BaseException) -> None:
        self._swarm, self._k, self._exc = swarm, k, exc
        self.run_id, self.transport = swarm.run_id, swarm.transport

    def start(self, configs) -> None:
        self._swarm.start(configs)

    def _count(self) -> None:
        self._k -= 1
        if self._k == 0:
            raise self._exc

    def command(self, commands, what):
        self._count()
        return self._swarm.command(commands, what)

    def submit(self, commands, what) -> None:
        """A command handed over without waiting for its reports (counted as one)."""
        self._count()
        self._swarm.submit(commands, what)

    def collect(self, agents=None):
        return self._swarm.collect(agents)

    def __getattr__(self, name: str):
        return getattr(self._swarm, name)

    def close(self) -> None:
        self._swarm.close()


@pytest.mark.parametrize("exc, why", [(KeyboardInterrupt(), "interrupted"),
                                      (RunError("agent 3 vanished", agent=3), "failed: RunError: agent 3 vanished")])
def test_partial_runs_are_labelled(paper, small, capsys, tmp_path, exc, why):
    sc, dz = paper
    horizon = 0.005
    path = tmp_path / "partial.mcap"
    swarm = _StopAt(simulation.make_swarm("inprocess", N), 300, exc)
    with pytest.raises(type(exc)):
        make_small_log(sc, dz, path, horizon=horizon, swarm=swarm)
    info = metadata(path)["run_info"]
    reached = info["virtual_time_reached_s"]
    assert info["completed"] is False and 0 < reached < horizon
    label = f"incomplete: stopped at {reached:.6g} s of {horizon:g} s ({why})"
    rc, out, err = _main(capsys, "count", path, "--json")
    assert rc == 0 and err == ""
    t = json.loads(out)
    assert (t["completed"], t["virtual_time_reached_s"], t["incomplete"]) == (False, reached, label)
    assert t["totals"]["triggers"] > 0
    rc, out, _ = _main(capsys, "count", path)
    assert rc == 0 and out.splitlines()[-1] == label
    # (--force: the two horizons differ; the savings are marked, the notes are those of before)
    rc, out, _ = _main(capsys, "compare", small.path, path, "--json", "--force")
    c = json.loads(out)
    assert [r["completed"] for r in c["runs"]] == [True, False]
    assert c["runs"][1]["incomplete"] == label and f"{c['runs'][1]['label']}: {label}" in c["notes"]
    rc, out, _ = _main(capsys, "compare", small.path, path, "--force")
    assert f"note: {c['runs'][1]['label']}: {label}" in out
    assert completion_label(path) == label and completion_label(small) is None
    # a complete run: completed, no label
    rc, out, _ = _main(capsys, "count", small.path, "--json")
    t = json.loads(out)
    assert (t["completed"], t["virtual_time_reached_s"], t["incomplete"]) == (True, SMALL_HORIZON, None)


# ---------------------------------------------------------------------- replay --check progress
def test_replay_check_progress(small, capsys):
    """Not on a terminal: a line at every 10 % of the re-run, on stderr (the progress of `run`);
    none when asked for none."""
    rc, out, err = _main(capsys, "replay", small.path, "--check")
    assert rc == 0 and "reproduces all" in out
    lines = [ln for ln in err.splitlines() if ln.startswith("st (inprocess): ")]
    pcts = [int(re.match(r"st \(inprocess\): (\d+)% \(", ln).group(1)) for ln in lines]
    assert pcts == list(range(10, 101, 10)), err
    assert lines[-1].startswith(f"st (inprocess): 100% ({SMALL_HORIZON:.3f}/{SMALL_HORIZON:.3f} s virtual")
