"""`bench --quick` runs end to end and reports every field.

No timing is asserted: the figures depend on the machine and its load. The checks are that every
section and every figure is there, that measured figures are finite numbers with
min <= median <= max, that counts are consistent, and that nothing is left running (conftest).
"""

from __future__ import annotations

import json
import math

import pytest

from orchestrator import bench
from orchestrator.cli import main

STAT = ("median", "min", "max", "n")
RATES = ("events_per_s", "messages_per_s", "us_per_event", "wall_s", "loop_s")


def _check_stat(s: dict, where: str, measured: bool = True) -> None:
    assert set(STAT) <= set(s), f"{where}: {s}"
    if measured:
        assert s["n"] >= 1, where
        for k in ("median", "min", "max"):
            assert isinstance(s[k], float) and math.isfinite(s[k]), f"{where}.{k} = {s[k]!r}"
        assert s["min"] <= s["median"] <= s["max"], where


@pytest.fixture(scope="module")
def result():
    import contextlib
    import io

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(["bench", "--quick", "--json"])
    assert rc == 0, err.getvalue()
    return json.loads(out.getvalue()), err.getvalue()


@pytest.mark.slow  # `bench --quick` takes 18 s
def test_quick_reports_every_section(result):
    res, err = result
    assert set(res) >= {"machine", "settings", "zenoh", "paper_st", "event_steps", "startup", "et",
                        "scale", "targets", "elapsed_s"}
    assert res["settings"]["quick"] is True and res["settings"]["repeat"] == 1
    assert "[a]" in err and "[e]" in err  # progress on stderr, not stdout


@pytest.mark.slow  # `bench --quick` takes 18 s
def test_zenoh_latencies(result):
    z = result[0]["zenoh"]
    assert z["samples"] > 0 and z["payload_bytes"] > 0
    for key in ("grant_rtt_us", "grant_rtt_callback_us", "client_rtt_us", "fanout3_us"):
        for q in ("median", "p10", "p90"):
            _check_stat(z[key][q], f"zenoh.{key}.{q}")
        assert z[key]["p10"]["median"] <= z[key]["median"]["median"] <= z[key]["p90"]["median"]
        assert z[key]["median"]["median"] > 0
    _check_stat(z["reference_us"], "zenoh.reference_us")
    _check_stat(z["reference_client_us"], "zenoh.reference_client_us")
    for k in ("grant", "fanout3", "reference"):  # CPU time of all processes (Linux: /proc)
        _check_stat(z["cpu_us"][k], f"zenoh.cpu_us.{k}")
    assert z["cpu_us"]["reference"]["median"] == pytest.approx(
        z["cpu_us"]["grant"]["median"] + z["cpu_us"]["fanout3"]["median"])


@pytest.mark.slow  # `bench --quick` takes 18 s
def test_paper_st(result):
    p = result[0]["paper_st"]
    assert p["scenario"] == "paper" and p["horizon_s"] > 0 and p["reference_us"] > 0
    for tr in ("zenoh", "inprocess"):
        f = p[tr]
        assert f["events"] > 8 and f["messages"] > 0 and f["triggers"] == f["events"] - 8
        for k in RATES:
            _check_stat(f[k], f"paper_st.{tr}.{k}")
    # the same scenario gives the same events over both transports
    assert p["zenoh"]["events"] == p["inprocess"]["events"]
    assert p["zenoh"]["messages"] == p["inprocess"]["messages"]
    for k in ("ratio_to_reference", "ratio_to_reference_client"):
        _check_stat(p["zenoh"][k], f"paper_st.zenoh.{k}")
    for k in ("zenoh_over_inprocess", "transport_us_per_event", "transport_ratio_to_reference"):
        _check_stat(p[k], f"paper_st.{k}")
    for tr in ("zenoh", "inprocess"):
        c = p[tr]["cpu_us_per_event"]
        for part in ("orchestrator", "agents", "total"):
            _check_stat(c[part], f"paper_st.{tr}.cpu.{part}")
        assert c["total"]["median"] == pytest.approx(c["orchestrator"]["median"] + c["agents"]["median"])
    assert p["inprocess"]["cpu_us_per_event"]["agents"]["median"] == 0.0  # no agent processes
    for k in ("cpu_floor_us", "cpu_floor_ratio_to_reference"):
        _check_stat(p["zenoh"][k], f"paper_st.zenoh.{k}")
    fl = p["inprocess_floor"]
    for k in ("recording_us", "wire_us", "total_us", "max_events_per_s"):
        _check_stat(fl[k], f"paper_st.inprocess_floor.{k}")
    assert fl["total_us"]["median"] == pytest.approx(fl["recording_us"]["median"] + fl["wire_us"]["median"])
    # the floor is a part of what a real in-process event costs
    assert fl["total_us"]["median"] < p["inprocess"]["us_per_event"]["median"]


@pytest.mark.slow  # `bench --quick` takes 18 s
def test_event_steps(result):
    f = result[0]["event_steps"]
    assert f["instants"] > 100  # the one-agent instants of the traced run
    kinds = [st["kind"] for st in f["steps"]]
    assert kinds.count("transport") == 4 and set(kinds) == {"transport", "python", "both"}
    for st in f["steps"]:
        _check_stat(st["median_us"], f"event_steps.{st['step']}")
        assert st["median_us"]["median"] >= 0
    for k in ("transport_us", "python_us", "serve_us", "total_median_us", "us_per_event"):
        _check_stat(f[k], f"event_steps.{k}")
    # the steps are consecutive: their medians add up to about the chain's median
    total = sum(st["median_us"]["median"] for st in f["steps"])
    assert 0.5 * f["total_median_us"]["median"] <= total <= 2.0 * f["total_median_us"]["median"]


@pytest.mark.slow  # `bench --quick` takes 18 s
def test_startup_and_memory(result):
    res = result[0]
    rows = res["startup"]
    sizes = res["settings"]["sizes"]
    assert [(r["n"], r["launcher"]) for r in rows] == [(n, "fork") for n in sizes] + [(sizes[0], "exec")]
    for r in rows:
        for k in ("ready_s", "ready_ms_per_agent", "rss_mib_per_agent"):
            _check_stat(r[k], f"startup[{r['n']}, {r['launcher']}].{k}")
        assert r["memory"] in ("pss", "rss")
        _check_stat(r["pss_mib_per_agent"], "pss", measured=r["memory"] == "pss")


@pytest.mark.slow  # `bench --quick` takes 18 s
def test_et(result):
    e = result[0]["et"]
    assert e["checks"] == round(e["horizon_s"] / e["monitor_period_s"]) and e["agents"] == 8
    for tr in ("zenoh", "inprocess"):
        assert e[tr]["messages"] > 0
        for k in ("wall_s", "loop_s", "us_per_check", "us_per_agent_check", "messages_per_s"):
            _check_stat(e[tr][k], f"et.{tr}.{k}")
    assert e["zenoh"]["messages"] == e["inprocess"]["messages"]


@pytest.mark.slow  # `bench --quick` takes 18 s
def test_scale(result):
    res = result[0]
    s = res["scale"]
    cfg = res["settings"]
    got = [(r["transport"], r["n"]) for r in s["rows"]]
    assert got == ([("zenoh", n) for n in cfg["scale_zenoh_sizes"]]
                   + [("inprocess", n) for n in cfg["scale_inprocess_sizes"]])
    for r in s["rows"]:
        assert r["events"] >= r["n"] and r["scenario"] == f"ring{r['n']}"
        for k in RATES:
            _check_stat(r[k], f"scale.{r['transport']}.{r['n']}.{k}")
    ev = s["events"]
    assert ev["horizons_s"][0] < ev["horizons_s"][1]
    for tr in ("zenoh", "inprocess"):
        x = ev[tr]
        assert x["events"][0] < x["events"][1]
        assert x["event_ratio"] == pytest.approx(x["events"][1] / x["events"][0])
        for k in ("wall_ratio", "linearity"):
            _check_stat(x[k], f"scale.events.{tr}.{k}")


@pytest.mark.slow  # `bench --quick` takes 18 s
def test_targets(result):
    t = result[0]["targets"]
    assert set(t) == {"ready_32_s", "ready_64_s", "st_zenoh_ratio", "inprocess_events_per_s"}
    for k in ("st_zenoh_ratio", "inprocess_events_per_s"):
        assert isinstance(t[k]["value"], float) and isinstance(t[k]["met"], bool)
    for k in ("ready_32_s", "ready_64_s"):  # --quick starts 8 and 16 agents only
        assert t[k]["value"] is None and t[k]["met"] is None


@pytest.mark.slow  # `bench --quick` takes 18 s
def test_table_has_every_section(result):
    text = bench.format_report(result[0])
    for head in ("(a) raw Zenoh", "(b) paper scenario, ST", "(f) one ST event over Zenoh",
                 "no event can take less than", "(c) agent start-up", "(d) paper scenario, ET",
                 "(e) scale", "against events", "targets\n"):
        assert head in text


def test_settings_and_ring_family():
    cfg = bench.settings(quick=False)
    assert cfg["sizes"] == [8, 32, 64] and 128 in cfg["scale_inprocess_sizes"]
    assert 128 not in cfg["scale_zenoh_sizes"]
    assert 128 in bench.settings(full=True)["scale_zenoh_sizes"]
    with pytest.raises(ValueError):
        bench.settings(repeat=0)
    sc = bench.ring_scenario(12, horizon=1e-4)
    assert sc.n_agents == 12 and sc.horizon == 1e-4 and sc.monitor_period < sc.horizon
    assert 0 < sc.beta < 2 * sc.graph.lambda_2
    assert bench.ring_scenario(128).graph.family == "ring_chords"


def test_bad_options_exit_2(capsys):
    assert _exit(["bench", "--sizes", "8,x"]) == 2
    assert _exit(["bench", "--repeat", "0"]) == 2


def _exit(argv):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    return exc.value.code


def test_stat_and_helper_usage(capsys):
    assert bench.stat([3.0, None, 1.0, float("nan"), 2.0]) == {"median": 2.0, "min": 1.0, "max": 3.0, "n": 3}
    assert bench.stat([])["n"] == 0
    from orchestrator.bench.__main__ import main as helper_main

    assert helper_main(["--echo"]) == 2
    assert "usage: python -m orchestrator.bench" in capsys.readouterr().err
