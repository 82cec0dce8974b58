"""`load_run`: a log read back as arrays, checked against the records, the tallies and
`count --json`; the README's example run as written; network fields, interrupted logs, pandas."""

from __future__ import annotations

import doctest
import json
import re
import shlex
import struct
import sys
from pathlib import Path

import numpy as np
import pytest

from agent.records import (NS, ErrorRecord, EventRecord, FormationRecord, MessageRecord,
                           StateRecord, agent_topics)
from orchestrator import cli, load_run
from orchestrator.errors import LogError
from orchestrator.log import EVENT_FIELDS, MESSAGE_FIELDS, Recorder, RunLog, open_log

ROOT = Path(__file__).resolve().parent.parent
SECTION = "## Reading a log in Python"


def _readme_section() -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert SECTION in text
    body = text.split(SECTION, 1)[1]
    return re.split(r"^## ", body, maxsplit=1, flags=re.M)[0]


@pytest.fixture(scope="module")
def readme_dir(tmp_path_factory):
    """A directory where the README section's `run` command was run (its log in logs/)."""
    d = tmp_path_factory.mktemp("readme")
    [cmd] = [ln for ln in _readme_section().splitlines() if ln.startswith("python -m orchestrator run")]
    argv = shlex.split(cmd)[3:]
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(d)
        assert cli.main(argv + ["-qq"]) == 0
    return d


@pytest.fixture(scope="module")
def log_path(readme_dir) -> Path:
    return readme_dir / "logs" / "paper_st_seed0.mcap"


@pytest.fixture(scope="module")
def run(log_path) -> RunLog:
    return load_run(log_path)


def test_readme_example_runs_as_written(readme_dir, monkeypatch):
    blocks = re.findall(r"```python\n(.*?)```", _readme_section(), flags=re.S)
    assert blocks
    monkeypatch.chdir(readme_dir)
    parser, runner = doctest.DocTestParser(), doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    for k, block in enumerate(blocks):
        test = parser.get_doctest(block, {}, f"README.md, {SECTION[3:]}, block {k + 1}", "README.md", 0)
        runner.run(test, out=lambda s: sys.stdout.write(s))
    result = runner.summarize(verbose=False)
    assert result.attempted > 0 and result.failed == 0


def test_load_run_matches_the_log(run, log_path, capsys):
    log = open_log(log_path)
    n_ag = 8
    forms = list(log.typed_records(["/formation"]))
    states = list(log.typed_records(agent_topics(n_ag, ["state"])))
    events = list(log.typed_records(agent_topics(n_ag, ["event"])))
    messages = list(log.typed_records(agent_topics(n_ag, ["message"])))
    T = len(forms)
    assert T == 51
    assert run.x.shape == run.x_hat.shape == run.z.shape == (n_ag, T, 3)
    assert run.e_norm.shape == run.p_norm.shape == run.eps_norm.shape == (n_ag, T)
    assert run.t.shape == run.t_ns.shape == run.D.shape == (T,)
    assert (run.n_agents, run.n) == (n_ag, 3)
    assert np.array_equal(run.t_ns, [f.t_ns for f in forms])
    assert np.array_equal(run.t, [f.t_ns / NS for f in forms])
    assert np.array_equal(run.D, [f.D for f in forms])
    for key in ("x", "x_hat", "z", "p_norm", "e_norm", "eps_norm"):
        for i in range(1, n_ag + 1):
            want = [getattr(s, key) for s in states if s.agent == i]
            assert np.array_equal(getattr(run, key)[i - 1], want), (key, i)
    # the final D: the last /formation record, the tallies, and count --json
    capsys.readouterr()
    assert cli.main(["count", str(log_path), "--json"]) == 0
    counted = json.loads(capsys.readouterr().out)
    assert run.D[-1] == forms[-1].D == counted["settling"]["D_final"] == run.tallies["settling"]["D_final"]
    assert run.settling == counted["settling"]
    # one row per record, in log order
    assert run.events.dtype.names == EVENT_FIELDS and run.messages.dtype.names == MESSAGE_FIELDS
    assert len(run.events) == counted["totals"]["triggers"] + n_ag   # + the sample at t = 0
    assert len(run.messages) == counted["totals"]["messages"]
    assert int(run.messages["bytes"].sum()) == counted["totals"]["bytes"]
    assert run.events.tolist() == [(e.t_ns, e.agent, e.condition, e.p_norm, e.e_norm, e.eps_norm,
                                    e.next_ns, e.t_sample_ns) for e in events]
    assert run.messages.tolist() == [(m.t_ns, m.sender, m.receiver, m.kind, m.nbytes, m.arrival_ns,
                                      m.fate, m.resent) for m in messages]
    assert set(run.messages["fate"].tolist()) == {""}          # no network in this run
    # the run
    assert (run.rule, run.mode, run.conditions) == ("st", "scheduled", ("55", "58"))
    assert (run.transport, run.completed, run.horizon, run.virtual_time_reached_s) == \
        ("inprocess", True, 0.05, 0.05)
    assert run.run_id == log.metadata()["run_info"]["run_id"]
    assert run.finished and run.errors == ()
    assert run.scenario == log.metadata()["scenario"] and run.design == log.metadata()["design"]
    sc = run.to_scenario()
    assert sc.n_agents == n_ag and sc.horizon == 0.05 and sc.to_dict() == run.scenario
    for a in (run.x, run.t, run.D, run.events, run.messages):
        assert not a.flags.writeable


def test_network_fields_and_errors(tmp_path):
    """A log written record by record: fates, arrivals, resent queries, t_k, an error record."""
    path = tmp_path / "net.mcap"
    rec = Recorder(path, 2, {"run": {"rule": "st", "mode": "scheduled", "conditions": ["55", "58"]}})
    evs = [EventRecord(0, 1, "init", 1.0, 1.0, 0.5, 2_000, {"T1": 2e-6}),
           EventRecord(0, 2, "init", 2.0, 2.0, 0.25, 3_000),
           EventRecord(2_500, 1, "55", 1.5, 0.1, 0.2, 9_000, {"T1": 7e-6}, 2_000, ((2, 500),))]
    msgs = [MessageRecord(0, 1, 2, "query", 15, 100, "delivered"),
            MessageRecord(100, 2, 1, "reply", 79, -1, "lost"),
            MessageRecord(1_000, 1, 2, "query", 15, -1, "outage", True),
            MessageRecord(2_000, 2, 1, "reply", 43, 2_500, "delivered")]
    for m in msgs[:2]:
        rec.message(m)
    rec.event(evs[0])
    rec.event(evs[1])
    for k in range(3):
        for i in (1, 2):
            rec.state(StateRecord(k * 1_000, i, [k, i, 0.0], [k, 0.0, i], [0.5 * i, k, 0.0], 1.0, 0.5, 0.25))
        rec.formation(FormationRecord(k * 1_000, 3.0 - k))
        if k == 1:
            rec.message(msgs[2])
    rec.message(msgs[3])
    rec.event(evs[2])
    rec.error(ErrorRecord(2_500, 2, "RunError: agent 2 hung"))
    rec.finish()
    r = load_run(path)
    typed = list(open_log(path).typed_records(agent_topics(2, ["event"])))
    assert r.events.tolist() == [(e.t_ns, e.agent, e.condition, e.p_norm, e.e_norm, e.eps_norm,
                                  e.next_ns, e.t_sample_ns) for e in typed]
    assert r.events["t_sample_ns"].tolist() == [-1, -1, 2_000]
    assert r.messages.tolist() == [(m.t_ns, m.sender, m.receiver, m.kind, m.nbytes, m.arrival_ns,
                                    m.fate, m.resent) for m in msgs]
    assert r.errors == (ErrorRecord(2_500, 2, "RunError: agent 2 hung"),)
    assert r.x.shape == (2, 3, 3) and r.x[1, 2].tolist() == [2, 2, 0] and r.D.tolist() == [3, 2, 1]
    assert r.completed is None and r.tallies is None and r.virtual_time_reached_s == 2.5e-6


def test_a_run_under_a_network(paper, tmp_path):
    """Fates, arrivals and re-sent queries of a real run with delays and losses."""
    from orchestrator import simulation
    from orchestrator.scenario import load_scenario

    sc, dz = paper
    toml = tmp_path / "net.toml"
    toml.write_text(sc.with_overrides(horizon=0.05).to_toml()
                    + "\n[network]\ndelay = 1e-4\nloss = 0.1\nretries = 1\n", encoding="utf-8")
    net = load_scenario(toml)
    res = simulation.run(net, dz, "st", simulation.make_swarm("inprocess", net.n_agents),
                         simulation.RunOptions(path=tmp_path / "net.mcap", progress=False))
    r = load_run(res.path)
    typed = list(open_log(res.path).typed_records(agent_topics(net.n_agents, ["message"])))
    assert r.messages.tolist() == [(m.t_ns, m.sender, m.receiver, m.kind, m.nbytes, m.arrival_ns,
                                    m.fate, m.resent) for m in typed]
    totals = r.tallies["totals"]
    fates = r.messages["fate"]
    assert len(r.messages) == totals["messages"]
    assert (int((fates == "delivered").sum()), int((fates == "lost").sum())) == \
        (totals["delivered"], totals["lost"]) and totals["lost"] > 0
    assert int(r.messages["resent"].sum()) == totals["resent"] > 0
    delivered = r.messages[fates == "delivered"]
    assert (delivered["arrival_ns"] > delivered["t_ns"]).all()
    assert (r.messages[fates == "lost"]["arrival_ns"] == -1).all()
    assert (r.events["t_sample_ns"] >= 0).all() and (r.events["t_sample_ns"] <= r.events["t_ns"]).all()


def _cut_summary(src: Path, dst: Path) -> Path:
    """A copy without its summary and footer, cut at the DataEnd record (the run's closing
    metadata, written before the summary, stay)."""
    data = src.read_bytes()
    op, length, summary_start = struct.unpack("<BQQ", data[-8 - 29:-8][:17])
    assert op == 0x02 and length == 20
    dst.write_bytes(data[:summary_start - 13])
    return dst


def test_interrupted_log_reads_the_same(run, log_path, tmp_path):
    r = load_run(_cut_summary(log_path, tmp_path / "cut.mcap"))
    assert not r.finished and run.finished
    assert (r.tallies, r.completed, r.virtual_time_reached_s) == (run.tallies, True, 0.05)
    for key in ("t", "x", "x_hat", "z", "e_norm", "D", "events", "messages"):
        assert np.array_equal(getattr(r, key), getattr(run, key)), key


def test_bad_input_is_a_log_error(tmp_path):
    bad = tmp_path / "not.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(LogError, match="not an MCAP file"):
        load_run(bad)
    with pytest.raises(LogError, match="no such file"):
        load_run(tmp_path / "missing.mcap")


def test_to_pandas(run):
    pd = pytest.importorskip("pandas")
    frames = run.to_pandas()
    assert sorted(frames) == ["events", "formation", "messages", "states"]
    st = frames["states"]
    assert isinstance(st, pd.DataFrame) and len(st) == run.n_agents * run.t.size
    agent3 = st[st["agent"] == 3]
    assert np.array_equal(agent3["t"], run.t) and np.array_equal(agent3["z1"], run.z[2, :, 1])
    assert np.array_equal(frames["formation"]["D"], run.D)
    assert len(frames["events"]) == len(run.events) and len(frames["messages"]) == len(run.messages)
    assert list(frames["events"].columns) == ["t_ns", "t", *EVENT_FIELDS[1:]]
    assert frames["events"]["condition"].tolist() == run.events["condition"].tolist()


def test_to_pandas_without_pandas_names_the_extra(run, monkeypatch):
    monkeypatch.setitem(sys.modules, "pandas", None)   # `import pandas` now fails
    with pytest.raises(ImportError, match=re.escape("formation-cosim[pandas]")):
        run.to_pandas()
