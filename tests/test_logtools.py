"""Log tools on logs of short in-process runs: count, replay (timeline, --publish, --check),
plot, compare, the Foxglove schemas and layout, and bad input (exit 2, one line, no traceback)."""

from __future__ import annotations

import json
import re
import struct
import threading
import time
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.writer import Writer

from agent.records import NS, EventRecord, MessageRecord, agent_topics
from orchestrator import cli, plot, replay, simulation
from orchestrator.log import (PROFILE, SCHEMAS, Recorder, has_summary, iter_records, metadata, open_log,
                              scan_tallies, tallies)

#: The runs' horizon: every kind of record, hundreds of ST events and 50 ET checks (the tools'
#: behaviour does not depend on the length; the checks of every record take it in proportion).
HORIZON = 0.05
ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def runs(paper, tmp_path_factory):
    """One short ST run and one short ET run of the paper scenario: {rule: RunResult}."""
    d = tmp_path_factory.mktemp("logs")
    sc, dz = paper
    sc = sc.with_overrides(horizon=HORIZON)
    return {rule: simulation.run(sc, dz, rule, simulation.make_swarm("inprocess", sc.n_agents),
                                 simulation.RunOptions(path=d / f"paper_{rule}.mcap", progress=False))
            for rule in ("st", "et")}


def _main(capsys, *argv) -> tuple[int, str, str]:
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def _cut_summary(src: Path, dst: Path) -> Path:
    """A copy of a finished log without its summary and footer (as if the run was interrupted
    just before `finish`): cut at the DataEnd record, a record boundary."""
    data = src.read_bytes()
    footer = data[-8 - 29:-8]  # footer record: opcode, length, summary_start, ...
    op, length, summary_start = struct.unpack("<BQQ", footer[:17])
    assert op == 0x02 and length == 20
    dst.write_bytes(data[:summary_start - 13])  # DataEnd: opcode + length + crc = 13 bytes
    return dst


# ---------------------------------------------------------------------- count
@pytest.mark.parametrize("rule", ["st", "et"])
def test_count_json_matches_the_run(runs, capsys, rule):
    res = runs[rule]
    rc, out, err = _main(capsys, "count", res.path, "--json")
    assert rc == 0 and err == ""
    t = json.loads(out)
    assert t["rule"] == rule and t["strategy"] == rule   # "strategy": the name older readers read
    assert t["agents"] == list(res.agents)
    assert t["totals"]["triggers"] == res.total_triggers
    assert t["totals"]["messages"] == res.total_messages
    for a in t["agents"]:  # DESIGN.md shape, plus kinds and inter-event times
        assert set(a["triggers"]["by_condition"]) == set(res.conditions)
        assert sum(a["messages"]["sent_by_kind"].values()) == a["messages"]["sent"]
        assert sum(a["messages"]["received_by_kind"].values()) == a["messages"]["received"]
        assert a["inter_event"]["min_s"] > 0
    kinds = {k for a in t["agents"] for k in a["messages"]["sent_by_kind"]}
    assert kinds == ({"query", "reply"} if rule == "st" else {"publication"})


def test_count_table(runs, capsys):
    res = runs["st"]
    rc, out, _ = _main(capsys, "count", res.path)
    assert rc == 0
    assert f"totals: {res.total_triggers} triggers, {res.total_messages} messages" in out
    for label in ("triggers under (55)", "triggers under (58)", "  query", "  reply",
                  "bytes received", "mean inter-event (ms)", "min inter-event (ms)"):
        assert label in out


def test_count_shows_the_versions_the_log_was_made_with(runs, capsys, tmp_path):
    """run_info records Python's and the libraries' versions and the OpenBLAS kernel (metadata:
    no record carries them); count prints them in one line, count --json as "versions"."""
    import platform
    from importlib import metadata as dists

    import mcap
    import msgpack
    import scipy

    res = runs["st"]
    info = metadata(res.path)["run_info"]
    want = {"python": platform.python_version(), "numpy": np.__version__,
            "scipy": scipy.__version__, "eclipse-zenoh": dists.version("eclipse-zenoh"),
            "mcap": mcap.__version__, "msgpack": ".".join(map(str, msgpack.version)),
            "formation-cosim": dists.version("formation-cosim")}
    versions = info["versions"]
    assert {k: v for k, v in versions.items() if k != "blas"} == want
    assert set(versions["blas"]) <= {"numpy", "scipy"}
    kernel = sorted(set(versions["blas"].values()))
    rc, out, _ = _main(capsys, "count", res.path)
    line = "made with: " + ", ".join(f"{k} {v}" for k, v in want.items())
    line += f" (OpenBLAS kernel {kernel[0]})" if len(kernel) == 1 else ""
    assert rc == 0 and line in out.splitlines()
    rc, out, _ = _main(capsys, "count", res.path, "--json")
    assert json.loads(out)["versions"] == versions
    assert not any("versions" in rec or want["numpy"] in json.dumps(rec)
                   for _t, _ns, rec in iter_records(res.path))
    # a log of an older version has none: no line, "versions": null
    meta = metadata(res.path)
    old = tmp_path / "old.mcap"
    rec = Recorder(old, meta["scenario"]["graph"]["n"], {k: meta[k] for k in ("scenario", "design", "run")})
    write = {"EventRecord": rec.event, "MessageRecord": rec.message, "StateRecord": rec.state,
             "FormationRecord": rec.formation, "ErrorRecord": rec.error}
    for r in open_log(res.path).typed_records():
        write[type(r).__name__](r)
    rec.finish({"tallies": meta["tallies"],
                "run_info": {k: v for k, v in info.items() if k != "versions"}})
    rc, out, _ = _main(capsys, "count", old)
    assert rc == 0 and "made with" not in out
    rc, out, _ = _main(capsys, "count", old, "--json")
    assert json.loads(out)["versions"] is None


def test_scan_equals_summary(runs):
    for res in runs.values():
        scanned = scan_tallies(res.path)
        summary = tallies(res.path)
        assert scanned["agents"] == summary["agents"]
        assert scanned["totals"] == summary["totals"]
        assert scanned["settling"] == summary["settling"]


def test_count_without_summary_scans_with_a_warning(runs, capsys, tmp_path):
    res = runs["st"]
    cut = _cut_summary(res.path, tmp_path / "interrupted.mcap")
    assert not has_summary(cut)
    rc, out, err = _main(capsys, "count", cut, "--json")
    assert rc == 0
    assert "warning:" in err and "no summary" in err
    t = json.loads(out)
    assert t["scanned"] is True
    assert t["agents"] == list(res.agents)


def test_count_of_a_recorder_never_finished(tmp_path, capsys, monkeypatch):
    """A Recorder closed without finish(): the chunks written so far are counted by a scan.
    (Chunks of 64 KiB instead of 1 MiB: the same few chunks of a tenth of the records. A queue
    of 512 makes the producer wait for the writer thread, so those chunks are surely written
    before the file is closed under it, however the threads are scheduled.)"""
    from orchestrator.log import writer

    monkeypatch.setattr(writer, "CHUNK_SIZE", 64 * 1024)
    monkeypatch.setattr(writer, "QUEUE_MAX", 512)
    path = tmp_path / "unfinished.mcap"
    rec = Recorder(path, 2, {"run": {"rule": "st", "conditions": ["55", "58"]}})
    for k in range(6_000):  # enough for a few chunks to reach the file
        rec.message(MessageRecord(k * 1000, 1 + k % 2, 2 - k % 2, "query", 15))
    rec._f.close()  # the process died: no finish, no summary, the last chunk lost
    n = sum(1 for _ in iter_records(path))
    assert 0 < n < 6_000
    rc, out, err = _main(capsys, "count", path, "--json")
    assert rc == 0 and "no summary" in err
    assert json.loads(out)["totals"]["messages"] == n


def test_count_answers_from_the_summary_fast(tmp_path):
    """A large finished log (2e5 messages here; 1e6 in the report) is counted without a scan."""
    n = 200_000
    path = tmp_path / "big.mcap"
    rec = Recorder(path, 8, {"run": {"rule": "et", "conditions": ["13", "14"]}})
    for k in range(n):
        rec.message(MessageRecord(k * 1000, 1 + k % 8, 1 + (k + 1) % 8, "publication", 45))
    agents = [{"id": i, "triggers": {"total": 0, "by_condition": {"13": 0, "14": 0}},
               "messages": {"sent": n // 8, "received": n // 8, "bytes_sent": 45 * n // 8},
               "inter_event": {"mean_s": None, "min_s": None}} for i in range(1, 9)]
    rec.finish({"tallies": {"rule": "et", "agents": agents,
                            "totals": {"triggers": 0, "messages": n}}})
    t0 = time.perf_counter()
    t = tallies(path)
    took = time.perf_counter() - t0
    assert t["totals"]["messages"] == n and "scanned" not in t
    assert took < 0.5, f"counting took {took:.3f} s"


# ---------------------------------------------------------------------- replay: timeline
def test_replay_timeline_has_every_event_in_order(runs, capsys):
    res = runs["st"]
    rc, out, _ = _main(capsys, "replay", res.path)
    assert rc == 0
    lines = out.splitlines()
    assert lines[0] == replay.HEADER
    rows = [ln.split() for ln in lines[1:]]
    times = [float(r[0]) for r in rows]
    assert times == sorted(times)
    events = [(int(round(float(r[0]) * 1e9)), int(r[1])) for r in rows if r[2] == "event"]
    recorded = [(rec["t_ns"], rec["agent"]) for topic, _, rec in iter_records(res.path)
                if topic.endswith("/event")]
    assert events == recorded
    assert len(events) == res.total_triggers + len(res.agents)  # + the initial samples
    assert sum(1 for r in rows if r[2] in ("query", "reply")) == res.total_messages


def test_replay_filters(runs, capsys):
    res = runs["st"]
    a3 = res.agents[2]
    rc, out, _ = _main(capsys, "replay", res.path, "--agent", 3, "--kind", "event")
    rows = [ln.split() for ln in out.splitlines()[1:]]
    assert rc == 0 and all(r[1] == "3" and r[2] == "event" for r in rows)
    assert len(rows) == a3["triggers"]["total"] + 1
    rc, out, _ = _main(capsys, "replay", res.path, "--agent", 3, "--kind", "query,reply")
    rows = [ln.split() for ln in out.splitlines()[1:]]
    assert len(rows) == a3["messages"]["sent"] + a3["messages"]["received"]
    assert all("3" in r[1].split("->") for r in rows)
    rc, out, _ = _main(capsys, "replay", res.path, "--from", 0.02, "--to", 0.03)
    times = [float(ln.split()[0]) for ln in out.splitlines()[1:]]
    assert times and min(times) >= 0.02 and max(times) <= 0.03
    rc, _, err = _main(capsys, "replay", res.path, "--kind", "bogus")
    assert rc == 2 and "bogus" in err


# ---------------------------------------------------------------------- replay --check
def _rewrite(src: Path, dst: Path, edit) -> None:
    """Copy a log record by record through a Recorder; ``edit(record)`` (an `agent.records`
    record) may return a changed one."""
    meta = metadata(src)
    n = meta["scenario"]["graph"]["n"]
    rec = Recorder(dst, n, {k: meta[k] for k in ("scenario", "design", "run")})
    write = {"EventRecord": rec.event, "MessageRecord": rec.message, "StateRecord": rec.state,
             "FormationRecord": rec.formation, "ErrorRecord": rec.error}
    for r in open_log(src).typed_records():
        r = edit(r)
        write[type(r).__name__](r)
    rec.finish({k: meta[k] for k in ("tallies", "run_info")})


def test_rewrite_copies_a_log_exactly(runs, tmp_path):
    """What the test below edits is otherwise the original, byte for byte."""
    res = runs["st"]
    copy = tmp_path / "copy.mcap"
    _rewrite(res.path, copy, lambda r: r)
    assert list(open_log(copy).checked_records()) == list(open_log(res.path).checked_records())


def test_replay_check_passes_on_the_untouched_log(runs, capsys):
    for rule, res in runs.items():
        rc, out, _ = _main(capsys, "replay", res.path, "--check")
        assert rc == 0, out
        assert f"all {res.total_triggers + len(res.agents)} events" in out
        assert f"{res.total_messages} messages" in out


def test_replay_check_names_the_edited_event(runs, capsys, tmp_path):
    import dataclasses

    res = runs["st"]
    target = {"k": 0, "done": None}

    def edit(r):
        if type(r) is EventRecord and r.agent == 2 and r.condition != "init":
            target["k"] += 1
            if target["k"] == 5:
                r = dataclasses.replace(r, t_ns=r.t_ns + 7)
                target["done"] = r
        return r

    edited = tmp_path / "edited.mcap"
    _rewrite(res.path, edited, edit)
    t_ns = target["done"].t_ns
    rc, out, _ = _main(capsys, "replay", edited, "--check")
    assert rc == 1
    assert "not reproduced" in out and "agent 2" in out
    assert f"({t_ns} ns)" in out or f"({t_ns - 7} ns)" in out


# ---------------------------------------------------------------------- replay --publish
def test_replay_publish_reaches_a_subscriber(runs, capsys):
    import zenoh

    from agent import keys, zenoh_config
    from orchestrator.launcher import free_port

    res = runs["st"]
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    got: list[tuple[str, bytes]] = []
    lock = threading.Lock()

    def on_sample(s):
        with lock:
            got.append((str(s.key_expr), s.payload.to_bytes()))

    with zenoh.open(zenoh_config.load("router", listen=endpoint)) as session:
        prefix = keys.replay(res.run_id, "")
        sub = session.declare_subscriber(prefix + "**", on_sample)
        rc, out, err = _main(capsys, "replay", res.path, "--publish", "--connect", endpoint,
                             "--speed", 0, "--wait", 0.5, "--kind", "event", "--to", 0.05)
        assert rc == 0, err
        expected = [(keys.replay(res.run_id, topic), data) for topic, _t, data, _rec in
                    open_log(res.path).checked_records(
                        [f"/agent_{i}/event" for i in range(1, 9)], None, 50_000_000)]
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            with lock:
                if len(got) >= len(expected):
                    break
            time.sleep(0.05)
        sub.undeclare()
    assert f"published {len(expected)} records" in out
    assert got == expected


def test_replay_publish_paces_to_virtual_time(runs):
    res = runs["st"]
    r = replay.publish(res.path, speed=1.0, wait=0, t_from=0.0, t_to=0.05, kinds=("event",))
    assert r.records > 0
    assert r.wall_s >= 0.045  # 0.05 s of virtual time at 1x


# ---------------------------------------------------------------------- plot
@pytest.fixture(scope="module")
def loaded(runs):
    """{rule: plot.RunData} of the two runs."""
    return {rule: plot.load(res.path) for rule, res in runs.items()}


def _by_agent(records, n: int, attr: str) -> list[np.ndarray]:
    return [np.array([getattr(r, attr) for r in records if r.agent == i]) for i in range(1, n + 1)]


@pytest.mark.parametrize("rule", ["st", "et"])
def test_plot_load_reads_what_the_log_holds(runs, loaded, rule):
    res, rd = runs[rule], loaded[rule]
    n = len(res.agents)
    log = open_log(res.path)
    assert (rd.rule, rd.n, rd.horizon, rd.conditions) == (rule, n, HORIZON, list(res.conditions))
    forms = list(log.typed_records(["/formation"]))
    assert len(forms) == int(round(HORIZON / 1e-3)) + 1
    assert np.array_equal(rd.D, [f.D for f in forms])
    assert np.array_equal(rd.t, [f.t_ns / NS for f in forms])
    assert rd.settling == res.settling
    states = list(log.typed_records(agent_topics(n, ["state"])))
    for key in ("x", "x_hat", "z", "e_norm"):
        got = getattr(rd, key)
        assert got.shape[:2] == (n, len(forms))
        for i, want in enumerate(_by_agent(states, n, key)):
            assert np.array_equal(got[i], want), (key, i + 1)
    events = list(log.typed_records(agent_topics(n, ["event"])))
    messages = list(log.typed_records(agent_topics(n, ["message"])))
    for a in res.agents:
        i = a["id"]
        ts, cs = rd.events[i]
        mine = [e for e in events if e.agent == i]
        assert len(ts) == a["triggers"]["total"] + 1                # + the sample at t = 0
        assert np.array_equal(ts, [e.t_ns / NS for e in mine])
        assert cs.tolist() == [e.condition for e in mine]
        assert len(rd.sent[i]) == a["messages"]["sent"]
        assert np.array_equal(rd.sent[i], [m.t_ns / NS for m in messages if m.sender == i])


def test_figures_draw_the_loaded_data(loaded):
    rd = loaded["st"]
    n = rd.n
    # D(t) on a log scale and the 5 % of D(0) level
    ax = plot.formation_spread([rd]).axes[0]
    assert np.array_equal(ax.lines[0].get_xdata(), rd.t)
    assert np.array_equal(ax.lines[0].get_ydata(), np.maximum(rd.D, 1e-300))
    assert np.allclose(ax.lines[1].get_ydata(), 0.05 * rd.settling["D0"])
    assert len(ax.lines) == 2 + (rd.settling["settling_5pct_D0"] is not None)
    # z_i1..z_i3 of every agent, whole run (left column) and the tail (right column)
    axes = plot.formation_error([rd]).axes
    assert len(axes) == 6
    lo, _ = plot._tail([rd])
    tail = rd.t >= lo - 1e-12
    for d in range(3):
        left, right = axes[2 * d], axes[2 * d + 1]
        assert len(left.lines) == n == len(right.lines)
        for i in range(n):
            assert np.array_equal(left.lines[i].get_ydata(), rd.z[i, :, d])
            assert np.array_equal(right.lines[i].get_xdata(), rd.t[tail])
            assert np.array_equal(right.lines[i].get_ydata(), rd.z[i, tail, d])
    # ||e_i|| of every agent
    ax = plot.measurement_error([rd]).axes[0]
    for i in range(n):
        assert np.array_equal(ax.lines[i].get_ydata(), rd.e_norm[i])
    # cumulative messages: one step per message, per agent and in total
    per_agent, total = plot.messages([rd]).axes[:2]
    for i in range(n):
        sent = np.sort(rd.sent[i + 1])
        assert np.array_equal(per_agent.lines[i].get_xdata(), np.r_[0.0, sent])
        assert np.array_equal(per_agent.lines[i].get_ydata(), np.arange(sent.size + 1))
    assert total.lines[0].get_ydata()[-1] == sum(len(v) for v in rd.sent.values())
    # trigger raster: every event of agent i on row i, at its instant
    ax = plot.triggers([rd]).axes[0]
    points = np.concatenate([c.get_offsets() for c in ax.collections])
    for i in range(1, n + 1):
        xs = np.sort(points[points[:, 1] == i, 0])
        assert np.array_equal(xs, np.sort(rd.events[i][0])), i
    assert len(points) == sum(len(v[0]) for v in rd.events.values())
    counts = {c: sum(int((cs == c).sum()) for _, cs in rd.events.values()) for c in rd.conditions}
    assert ax.get_title().endswith("(" + ", ".join(f"({c}): {k}" for c, k in counts.items()) + ")")
    # inter-event histogram: every gap between two events of an agent, counted once
    ax = plot.inter_event([rd]).axes[0]
    gaps = [int(p.get_label().split(", ")[1].split()[0]) for p in ax.patches]
    assert sum(gaps) == sum(len(v[0]) - 1 for v in rd.events.values())
    # paths of x_i - h_i in the plane (the last panel of the shape figure)
    last = plot.formation_shape([rd]).axes[-1]
    d = rd.x - (rd.x_hat - rd.z)
    for i in range(n):
        assert np.array_equal(last.lines[i].get_xdata(), d[i, :, 0])
        assert np.array_equal(last.lines[i].get_ydata(), d[i, :, 1])


def test_two_runs_overlaid_are_told_apart(loaded):
    et, st = loaded["et"], loaded["st"]
    n = et.n
    ax = plot.formation_error([et, st]).axes[0]
    assert len(ax.lines) == 2 * n
    for k, r in enumerate((et, st)):
        for i in range(n):
            line = ax.lines[k * n + i]
            assert line.get_linestyle() == plot.LINESTYLES[k]
            assert np.array_equal(line.get_ydata(), r.z[i, :, 0])
    ax = plot.formation_spread([et, st]).axes[0]
    d_lines = [ln for ln in ax.lines if ln.get_label().endswith(": D(t)")]
    assert [ln.get_label() for ln in d_lines] == ["et: D(t)", "st: D(t)"]
    assert np.array_equal(d_lines[0].get_ydata(), et.D) and np.array_equal(d_lines[1].get_ydata(), st.D)
    total = plot.messages([et, st]).axes[1]
    assert [ln.get_label() for ln in total.lines] == [f"et: {sum(map(len, et.sent.values()))} messages",
                                                      f"st: {sum(map(len, st.sent.values()))} messages"]
    assert len(plot.triggers([et, st]).axes) == 2          # one raster per run


def _png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", head[16:24])


def test_plot_command_writes_the_figures(runs, capsys, tmp_path):
    rc, out, _ = _main(capsys, "plot", runs["st"].path, "-o", tmp_path / "st")
    assert rc == 0
    written = [Path(p) for p in out.split()]
    assert sorted(written) == sorted(tmp_path.joinpath("st").iterdir())
    # every figure but those of a run under a network (this one has none)
    assert sorted(p.stem for p in written) == sorted(set(plot.FIGURES) - set(plot.NETWORK_ONLY))
    for p in written:
        assert _png_size(p) == plot.PIXELS[p.stem]
    rc, out, _ = _main(capsys, "plot", runs["et"].path, runs["st"].path, "-o", tmp_path / "both",
                       "--only", "formation_error", "messages")
    assert rc == 0
    assert [Path(p).name for p in out.split()] == ["formation_error.png", "messages.png"]
    assert sorted(p.name for p in tmp_path.joinpath("both").iterdir()) == ["formation_error.png",
                                                                          "messages.png"]
    rc, _, err = _main(capsys, "plot", runs["st"].path, "--only", "nope", "-o", tmp_path)
    assert rc == 2 and "nope" in err


# ---------------------------------------------------------------------- compare
def test_compare_matches_both_runs(runs, capsys):
    et, st = runs["et"], runs["st"]
    rc, out, _ = _main(capsys, "compare", et.path, st.path, "--json")
    assert rc == 0
    c = json.loads(out)
    assert [r["label"] for r in c["runs"]] == ["et", "st"]
    assert c["totals"]["messages"] == [et.total_messages, st.total_messages]
    assert c["totals"]["triggers"] == [et.total_triggers, st.total_triggers]
    assert c["totals"]["saving_pct"] == pytest.approx(100 * (1 - st.total_messages / et.total_messages))
    assert [a["messages"] for a in c["agents"]] == [[x["messages"]["sent"], y["messages"]["sent"]]
                                                    for x, y in zip(et.agents, st.agents)]
    assert c["settling"]["settling_5pct_D0"] == [et.settling.get("settling_5pct_D0"),
                                                 st.settling.get("settling_5pct_D0")]
    assert c["D_final"] == [et.settling["D_final"], st.settling["D_final"]]
    assert c["min_inter_event_s"] == [et.min_inter_event_s, st.min_inter_event_s]
    rc, out, _ = _main(capsys, "compare", et.path, st.path)
    assert rc == 0 and "messages, total" in out and "saving" in out
    assert re.search(rf"messages, total\s+{et.total_messages}\s+{st.total_messages}\s+\d+\.\d%", out)


def test_run_both_ends_with_the_comparison(capsys, tmp_path):
    rc, out, _ = _main(capsys, "run", "--rule", "both", "--transport", "inprocess",
                       "--horizon", 0.02, "--out", tmp_path, "--no-progress")
    assert rc == 0
    tail = out[out.rindex("comparison"):]
    assert "messages, total" in tail and "settling, 5% of D(0)" in tail


# ---------------------------------------------------------------------- Foxglove
def _foxglove_problems(schema: dict, where: str = "") -> list[str]:
    """What Foxglove's JSON Schema reader (@foxglove/mcap-support parseJsonSchema) rejects:
    an object without properties, a property whose type is not a single string, an array whose
    items have no single type."""
    problems = []
    if schema.get("type") != "object" or not isinstance(schema.get("properties"), dict):
        return [f"{where or 'root'}: not an object with properties"]
    for name, f in schema["properties"].items():
        path = f"{where}.{name}" if where else name
        t = f.get("type")
        if t == "object":
            problems += _foxglove_problems(f, path)
        elif t == "array":
            it = f.get("items", {}).get("type")
            if it not in ("boolean", "string", "number", "integer"):
                problems.append(f"{path}: array items of type {it!r}")
        elif t not in ("boolean", "string", "number", "integer"):
            problems.append(f"{path}: type {t!r}")
    return problems


#: The JSON Schema bytes of each channel as the recorder wrote them before `orchestrator.log.schema`
#: declared the records once: the declaration must give them byte for byte (the Event schema
#: since with the self-triggered fields ``bound`` and ``clamped``).
SCHEMA_BYTES = {
    "formation_cosim.Message": (
        '{"title":"formation_cosim.Message","description":"One payload that crossed from one ag'
        'ent to another.","type":"object","properties":{"t":{"type":"number"},"t_ns":{"type":"i'
        'nteger"},"sender":{"type":"integer"},"receiver":{"type":"integer"},"kind":{"type":"str'
        'ing","enum":["query","reply","publication","push"]},"bytes":{"type":"integer"},"fate":'
        '{"type":"string","enum":["delivered","lost","outage","dropped"]},"arrival_ns":{"type":'
        '"integer"},"resent":{"type":"boolean"}},"required":["t","t_ns","sender","receiver","ki'
        'nd","bytes"],"additionalProperties":false}'),
    "formation_cosim.Event": (
        '{"title":"formation_cosim.Event","description":"Agent i sampled p_i and updated its cont'
        'rol; condition is the paper\'s equation number (\'init\' for the sample at t = 0).","type":'
        '"object","properties":{"t":{"type":"number"},"t_ns":{"type":"integer"},"agent":{"type":"'
        'integer"},"condition":{"type":"string"},"p_norm":{"type":"number"},"e_norm":{"type":"num'
        'ber"},"eps_norm":{"type":"number"},"details":{"type":"object","properties":{"T1":{"type"'
        ':"number"},"T2":{"type":"number"},"phi1":{"type":"number"},"eps_watched":{"type":"number'
        '"}},"additionalProperties":{"type":"number"}},"bound":{"type":"string","enum":["T1","T2"'
        ',"T_local","horizon","min_interval"]},"clamped":{"type":"integer"},"t_sample_ns":{"type":"integer"},"ne'
        'ighbours":{"type":"array","items":{"type":"integer"}},"ages_ns":{"type":"array","items":'
        '{"type":"integer"}}},"patternProperties":{"^(next_t|T1|T2)$":{"type":["number","null"]}}'
        ',"required":["t","t_ns","agent","condition","p_norm","e_norm","eps_norm","next_t"],"addi'
        'tionalProperties":false}'),
    "formation_cosim.State": (
        '{"title":"formation_cosim.State","description":"Telemetry of agent i on the recording '
        'grid (not agent communication).","type":"object","properties":{"t":{"type":"number"},"'
        't_ns":{"type":"integer"},"agent":{"type":"integer"},"x":{"type":"array","items":{"type'
        '":"number"}},"x_hat":{"type":"array","items":{"type":"number"}},"z":{"type":"array","i'
        'tems":{"type":"number"}},"p_norm":{"type":"number"},"e_norm":{"type":"number"},"eps_no'
        'rm":{"type":"number"}},"required":["t","t_ns","agent","x","x_hat","z","p_norm","e_norm'
        '","eps_norm"],"additionalProperties":false}'),
    "formation_cosim.Formation": (
        '{"title":"formation_cosim.Formation","description":"Formation error D(t) = max_ij ||z_'
        'i - z_j|| on the recording grid.","type":"object","properties":{"t":{"type":"number"},'
        '"t_ns":{"type":"integer"},"D":{"type":"number"}},"required":["t","t_ns","D"],"addition'
        'alProperties":false}'),
    "formation_cosim.Error": (
        '{"title":"formation_cosim.Error","description":"Why the run failed.","type":"object","'
        'properties":{"t":{"type":"number"},"t_ns":{"type":"integer"},"message":{"type":"string'
        '"}},"patternProperties":{"^agent$":{"type":["integer","null"]}},"required":["t","t_ns"'
        ',"agent","message"],"additionalProperties":false}'),
}


def test_the_schema_declaration_gives_the_schemas_of_before():
    """The JSON Schemas derived from `schema` are those written before, byte for byte, and the
    recorder writes them (and their channels) in the same order."""
    from agent.records import dumps

    assert {name: dumps(s).decode() for name, s in SCHEMAS.items()} == SCHEMA_BYTES
    assert list(SCHEMAS) == list(SCHEMA_BYTES)


def test_every_record_kind_passes_its_declared_checks(tmp_path):
    """What `agent.records` writes for every kind (with and without the network fields) is what
    the schema declares: the reader's checks and the JSON Schemas both accept it, and the
    checks refuse a field the schema does not declare."""
    from agent.records import ErrorRecord, FormationRecord, StateRecord
    from orchestrator.log.checks import Checker

    recs = {"/agent_1/message": [MessageRecord(1000, 1, 2, "query", 15),
                                 MessageRecord(1000, 1, 2, "reply", 40, 2000, "delivered", True)],
            "/agent_2/event": [EventRecord(0, 2, "init", 1.0, 0.5, 0.25),
                               EventRecord(1000, 2, "55", 1.0, 0.5, 0.25, 3000, {"T1": 1e-6}, 500,
                                           ((1, 200), (3, -1)))],
            "/agent_3/state": [StateRecord(1000, 3, [1.0, 2.0], [0.5, 1.0], [0.1, 0.2], 1.0, 0.5, 0.0)],
            "/formation": [FormationRecord(1000, 2.5)],
            "/run/error": [ErrorRecord(1000, None, "RunError: stopped"), ErrorRecord(1000, 3, "x")]}
    check = Checker(3, frozenset({"55", "58", "init"}), 10_000)
    by_topic = {"message": "formation_cosim.Message", "event": "formation_cosim.Event",
                "state": "formation_cosim.State", "formation": "formation_cosim.Formation",
                "error": "formation_cosim.Error"}
    for topic, rs in recs.items():
        schema = SCHEMAS[by_topic[topic.rsplit("/", 1)[1]]]
        for r in rs:
            obj = json.loads(json.dumps(r.to_json()))
            assert check(topic, r.t_ns, obj) is None, (topic, r)
            jsonschema.validate(obj, schema)
            assert check(topic, r.t_ns, {**obj, "extra": 1}) == "unknown field(s) ['extra']"


def test_schemas_are_readable_by_foxglove():
    for name, s in SCHEMAS.items():
        assert _foxglove_problems(s) == [], name


def test_every_recorded_message_matches_its_schema(runs):
    from mcap.reader import make_reader

    for res in runs.values():
        with open(res.path, "rb") as f:
            reader = make_reader(f)
            assert reader.get_header().profile == PROFILE
            validators = {}
            n = 0
            for schema, channel, message in reader.iter_messages():
                assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
                if schema.id not in validators:
                    s = json.loads(schema.data)
                    jsonschema.Draft202012Validator.check_schema(s)
                    validators[schema.id] = jsonschema.Draft202012Validator(s)
                validators[schema.id].validate(json.loads(message.data))
                n += 1
        assert n > res.total_messages


def test_foxglove_layout_refers_to_recorded_fields(runs):
    layout = json.loads((ROOT / "foxglove" / "formation-cosim.layout.json").read_text())
    topics = {}
    for topic, _, rec in iter_records(runs["st"].path):
        topics.setdefault(topic, rec)
    paths = []
    for panel, cfg in layout["configById"].items():
        paths += [p["value"] for p in cfg.get("paths", [])]
        if "topicPath" in cfg:
            paths.append(cfg["topicPath"])
    assert any(p == "/formation.D" for p in paths)
    assert any(p.endswith("/event.condition") for p in paths)
    for p in paths:
        topic, _, field = p.partition(".")
        assert topic in topics, p
        value = topics[topic]
        for part in re.findall(r"[A-Za-z_]\w*|\[\d+\]", field):
            value = value[int(part[1:-1])] if part.startswith("[") else value[part]
        assert value is not None, p

    def ids(node):
        return [node] if isinstance(node, str) else ids(node["first"]) + ids(node["second"])
    assert sorted(ids(layout["layout"])) == sorted(layout["configById"])


# ---------------------------------------------------------------------- bad input
@pytest.fixture(scope="module")
def bad_files(runs, tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    text = d / "notes.mcap"
    text.write_text("these are not the logs you are looking for\n")
    data = runs["st"].path.read_bytes()
    truncated = d / "truncated.mcap"
    truncated.write_bytes(data[: len(data) // 2])
    other = d / "other_tool.mcap"
    with open(other, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="someone-else")
        sid = w.register_schema("std_msgs/String", "ros2msg", b"string data")
        cid = w.register_channel("/chatter", "cdr", sid)
        w.add_message(cid, log_time=1, data=b"\x00\x01\x00\x00\x03\x00\x00\x00hi\x00", publish_time=1)
        w.finish()
    return {"missing": d / "missing.mcap", "not MCAP": text, "truncated": truncated,
            "another tool": other}


COMMANDS = [("count", "{}"), ("count", "{} --json"), ("replay", "{}"), ("replay", "{} --check"),
            ("replay", "{} --publish --wait 0"), ("plot", "{} -o {out}"), ("compare", "{} {good}"),
            ("compare", "{good} {}")]


@pytest.mark.parametrize("kind", ["missing", "not MCAP", "truncated", "another tool"])
@pytest.mark.parametrize("command,args", COMMANDS)
def test_bad_input_is_one_line_and_exit_2(bad_files, runs, capsys, tmp_path, kind, command, args):
    bad = bad_files[kind]
    argv = [command] + args.format(bad, out=tmp_path, good=runs["st"].path).split()
    rc, out, err = _main(capsys, *argv)
    assert rc == 2, (argv, out, err)
    lines = [ln for ln in err.splitlines() if not ln.startswith("warning:")]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    assert str(bad) in lines[0]
    expect = {"missing": "no such file", "not MCAP": "not an MCAP file", "truncated": "truncated",
              "another tool": "another tool"}[kind]
    assert expect in lines[0]
