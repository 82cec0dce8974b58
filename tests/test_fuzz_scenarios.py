"""Fuzzed scenarios.

Every case is the built-in paper scenario with one (or a few) fields broken, written to a TOML
file and loaded from it, so each case has a known bad field. Each must give a ScenarioError whose
message names that field; a sample also goes through the CLI (`design` and `run --transport
inprocess`) and must exit 2 with a one-line ``error:`` first line and no traceback. Unsafe
expressions must never run: they would create a marker file, set an environment variable or call
os.system, and an audit hook watches for exec / os.system / subprocess while loading.

At the end, ``test_every_table_was_named`` checks that the refusals of the run named a field of
every table of the file (a generator that stopped producing cases for a table, or a loader that
stopped naming its fields, fails it).
"""

from __future__ import annotations

import contextlib
import copy
import io
import json
import math
import os
import re
import sys
import tempfile
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from orchestrator import cli
from orchestrator.errors import ScenarioError
from orchestrator.scenario import MAX_AGENTS, load_scenario, scenario_from_dict

PAPER_TOML = (resources.files("orchestrator") / "scenarios" / "paper.toml").read_text()
PAPER = tomllib.loads(PAPER_TOML)
#: The derivative of the paper's h (what sympy gives); an explicit h_dot skips nothing but sympy.
PAPER_H_DOT = ["-5*sin(t + pi*(i - 1)/4)", "5*cos(t + pi*(i - 1)/4)", "5*sin(t + pi*(i - 1)/4)"]

WORK = Path(tempfile.mkdtemp(prefix="fuzz_scenarios_"))
MARKER = WORK / "pwned"           # an unsafe expression that ran would create this ...
ENV_MARK = "FORMATION_COSIM_FUZZ_PWNED"  # ... or set this

_FUZZ = settings(deadline=None, database=None,
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                        HealthCheck.filter_too_much])


def fuzz(n: int) -> settings:
    return settings(_FUZZ, max_examples=n)

@pytest.fixture(scope="module", autouse=True)
def _remove_the_files():
    yield
    import shutil

    shutil.rmtree(WORK, ignore_errors=True)


#: How many bad files each generating test wrote.
GENERATED: dict[str, int] = {}
#: The fields named by the refusals so far (test_every_table_was_named reads them).
NAMED: set[str] = set()


# ---- a tiny TOML writer ---------------------------------------------------------------------

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k: str) -> str:
    return k if _BARE.match(k) else json.dumps(k)


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def to_toml(data: dict) -> str:
    lines = [f"{_key(k)} = {toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for k, v in data.items():
        if isinstance(v, dict):
            lines += ["", f"[{_key(k)}]"] + [f"{_key(kk)} = {toml_value(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


_COUNTER = [0]


def write(text: str | bytes) -> Path:
    _COUNTER[0] += 1
    path = WORK / f"case_{_COUNTER[0]:05d}.toml"
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text, encoding="utf-8")
    return path


# ---- what the message must show -------------------------------------------------------------

def names_field(exc: ScenarioError, want: tuple[str, ...]) -> bool:
    """Some problem's field is one of ``want`` (or inside it: want[k]..., want.x) and the text
    of the message shows it."""
    text = str(exc)
    for f, _, _ in exc.problems:
        for w in want:
            if (f == w or f.startswith(w + "[") or f.startswith(w + ".")) and f in text:
                return True
    return False


def expect_refusal(path: Path, want: tuple[str, ...], **overrides) -> ScenarioError:
    with no_code_runs():
        with pytest.raises(ScenarioError) as info:
            load_scenario(path, **overrides)
    exc = info.value
    assert names_field(exc, want), f"expected a problem at {want}; got:\n{exc}"
    assert "Traceback" not in str(exc)
    NAMED.update(f for f, _, _ in exc.problems)
    return exc


# ---- proof that nothing runs ------------------------------------------------------------------

_WATCH = {"on": False, "events": []}
_FLAGGED = ("os.system", "subprocess.Popen", "os.exec", "os.posix_spawn", "os.spawn",
            "os.fork", "os.putenv", "os.unsetenv", "ctypes.dlopen", "socket.connect")


def _audit(event: str, args) -> None:
    if not _WATCH["on"]:
        return
    if event in _FLAGGED:
        _WATCH["events"].append((event, repr(args)[:200]))
    elif event == "exec":  # exec() or eval() of a code object
        code = args[0] if args else None
        if str(getattr(code, "co_filename", "")).endswith(".py"):
            return  # a module's own code
        frame = sys._getframe(1)
        caller = frame.f_code.co_filename
        while frame is not None:  # an import in progress: namedtuple/dataclass code generation
            if frame.f_code.co_filename.startswith("<frozen importlib"):
                return
            frame = frame.f_back
        _WATCH["events"].append((event, f"{getattr(code, 'co_filename', '?')} from {caller}"))
    elif event == "open" and args and str(WORK) in str(args[0]) and "pwned" in str(args[0]):
        _WATCH["events"].append((event, repr(args)[:200]))


sys.addaudithook(_audit)


@contextlib.contextmanager
def no_code_runs():
    """Around one load: no exec of text, no os.system/subprocess/putenv, no marker afterwards."""
    calls = []
    real_system = os.system
    os.system = lambda cmd: calls.append(cmd) or 0  # type: ignore[assignment]
    _WATCH["events"].clear()
    _WATCH["on"] = True
    try:
        yield
    finally:
        _WATCH["on"] = False
        os.system = real_system
    assert not calls, f"os.system was called: {calls}"
    assert not _WATCH["events"], f"code ran while loading: {_WATCH['events']}"
    assert not MARKER.exists(), "an unsafe expression created the marker file"
    assert ENV_MARK not in os.environ, "an unsafe expression set an environment variable"


# ---- strategies -----------------------------------------------------------------------------

HUGE = 10**400  # a TOML integer beyond the float range

NOT_A_NUMBER = st.one_of(
    st.booleans(),
    st.text(alphabet="abc1.-e ", max_size=6),
    st.lists(st.floats(-5, 5), min_size=0, max_size=3),
    st.just({"value": 1.0}),
)
NON_FINITE = st.sampled_from([math.nan, math.inf, -math.inf, HUGE, -HUGE])


def not_positive():
    return st.one_of(st.sampled_from([0, 0.0, -0.0, -1]), st.floats(-1e300, -1e-300),
                     st.integers(-10**6, 0))


POSITIVE = {  # field -> refused values (besides wrong types and non-finite)
    "control.alpha": not_positive(),
    "control.beta": not_positive(),
    "control.gamma": not_positive(),
    "control.kappa": not_positive(),
    "thresholds.mu_e": st.one_of(not_positive(), st.floats(1.0, 1e300), st.just(1)),
    "thresholds.mu_E": not_positive(),
    "thresholds.a": not_positive(),
    "thresholds.tau": st.nothing(),
    "thresholds.sigma": st.nothing(),
    "thresholds.m1": st.nothing(),
    "thresholds.m2": st.nothing(),
    "run.horizon": st.one_of(not_positive(), st.floats(1.0001e4, 1e300), st.floats(1e-300, 9e-10)),
    "run.monitor_period": st.one_of(not_positive(), st.floats(1e-300, 9e-10), st.floats(1.5, 1e4)),
    "run.record_period": st.one_of(not_positive(), st.floats(1e-300, 9e-10)),
}

UNSAFE = [
    f"__import__('os').system('touch {MARKER}')",
    f"__import__('os').environ.setdefault('{ENV_MARK}', '1')",
    f"open('{MARKER}', 'w').write('x')",
    f"exec(\"open('{MARKER}', 'w')\")",
    f"eval(\"__import__('os').system('touch {MARKER}')\")",
    "().__class__.__bases__[0].__subclasses__()",
    "().__class__",
    "t.__class__",
    "t.real",
    "(lambda: 1)()",
    "lambda t: t",
    "[c for c in ().__class__.__mro__]",
    "globals()",
    "__builtins__",
    "getattr(t, 'real')",
    "breakpoint()",
    "compile('1', 'x', 'eval')",
    "9**9**9",
    "t**9**9**9",
    "2**10**10",
    "(x := 1)",
    "t if t else 1",
    "t < 1",
    "t and 1",
    "'abc'",
    "f'{t}'",
    "t[0]",
    "{1: 2}",
    "[t]",
    "(t, 1)",
    "sin(t, key=1)",
    "max(*[t, 1])",
    "1j",
    "True",
    "None",
    "...",
    "1e999",
    "1" * 400,
    "t +",
    "sin(",
    "unknown(t)",
    "x",
    "os",
    "sin",
    "min(t)",
    "atan2(t)",
    "",
    "   ",
    "\x00",
    "+".join(["t"] * 1001),          # longer than MAX_LENGTH
    "-(" * 300 + "t" + ")" * 300,    # deeper than MAX_DEPTH
    "sin(" * 150 + "t" + ")" * 150,  # too deep for sympy to differentiate
    "t/0",
    "1/(t-t)",
    "log(0)*t",
    "t**t**t**t**t**t**t**t**t**t**t**t**t**t**t**t**t**t**t**t**t**t**t**t**t**t**t**t**t",
]


@st.composite
def unsafe_expression(draw) -> str:
    core = draw(st.sampled_from(UNSAFE))
    wrap = draw(st.sampled_from(["{}", "5*cos(t) + {}", "{} * t", "sin({})", "-({})", "({})**2"]))
    if core.strip() in ("", "t +", "sin(") or len(core) > 500:
        return core  # keep these as they are (empty, truncated, or already too long)
    return wrap.format(core)


# Each case: (data, acceptable fields, what). data is a dict in the TOML layout.
Case = tuple[dict, tuple[str, ...], str]


def base() -> dict:
    return copy.deepcopy(PAPER)


@st.composite
def bad_scalar(draw) -> Case:
    field = draw(st.sampled_from(sorted(POSITIVE)))
    sec, key = field.split(".")
    value = draw(st.one_of(NOT_A_NUMBER, NON_FINITE, POSITIVE[field]))
    d = base()
    d[sec][key] = value
    want = (field,)
    if field == "run.horizon" and isinstance(value, float) and math.isfinite(value) and 0 < value < 1e-4:
        want = (field, "run.monitor_period")
    return d, want, f"{field} = {value!r}"


def _is_num(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


@st.composite
def bad_enum(draw) -> Case:
    d = base()
    field = draw(st.sampled_from(["run.rule", "run.strategy", "run.reading_14", "initial.seed",
                                  "name", "description"]))
    if field in ("run.rule", "run.strategy"):  # run.strategy: the former name of run.rule
        v = draw(st.one_of(st.sampled_from(["", "ST", "event", "st,et", "all"]), st.integers(),
                           st.booleans(), st.lists(st.just("st"), max_size=2)))
        d["run"].pop("strategy", None)
        d["run"].pop("rule", None)
        d["run"][field.split(".")[1]] = v
    elif field == "run.reading_14":
        v = draw(st.one_of(st.sampled_from(["", "Stale", "literally", "14"]), st.floats(),
                           st.booleans()))
        d["run"]["reading_14"] = v
    elif field == "initial.seed":
        v = draw(st.one_of(st.integers(max_value=-1), st.floats(allow_nan=True), st.booleans(),
                           st.text(max_size=4), st.lists(st.integers(0, 3), max_size=2)))
        d["initial"]["seed"] = v
    elif field == "name":
        v = draw(st.one_of(st.just(""), st.integers(), st.booleans(), st.lists(st.text(max_size=3))))
        d["name"] = v
    else:
        v = draw(st.one_of(st.integers(), st.booleans(), st.lists(st.text(max_size=3), min_size=1)))
        d["description"] = v
    return d, (field,), f"{field} = {v!r}"


MATRICES = ("model.A", "model.B", "model.C", "observer.G", "initial.x", "initial.x_hat")


def _get_matrix(d: dict, field: str) -> list:
    sec, key = field.split(".")
    if sec == "initial":
        d["initial"].pop("seed", None)
        d["initial"]["x"] = np.round(np.random.default_rng(0).uniform(-10, 10, (8, 3)), 3).tolist()
        d["initial"]["x_hat"] = np.zeros((8, 3)).tolist()
    return d[sec][key]


@st.composite
def bad_matrix(draw) -> Case:
    field = draw(st.sampled_from(MATRICES))
    d = base()
    M = _get_matrix(d, field)
    sec, key = field.split(".")
    kind = draw(st.sampled_from(["entry", "drop_row", "drop_col", "add_col", "ragged", "flat",
                                 "scalar", "empty", "empty_row", "deeper"]))
    want: tuple[str, ...] = (field,)
    if kind == "entry":
        r = draw(st.integers(0, len(M) - 1))
        c = draw(st.integers(0, len(M[0]) - 1))
        M[r][c] = draw(st.one_of(NOT_A_NUMBER, NON_FINITE))
        want = (f"{field}[{r}][{c}]",)
    elif kind == "drop_row":
        del M[draw(st.integers(0, len(M) - 1))]
        if not M:
            d[sec][key] = M  # an empty matrix
    elif kind == "drop_col":
        c = draw(st.integers(0, len(M[0]) - 1))
        for row in M:
            del row[c]
        if field == "model.B":  # a 3 x 2 B is a valid shape: the formation becomes infeasible
            want = ("model.B", "formation.h")
    elif kind == "add_col":
        assume(field != "model.B")  # a 3 x 4 B is valid
        for row in M:
            row.append(draw(st.floats(-3, 3)))
    elif kind == "ragged":
        r = draw(st.integers(1, len(M) - 1)) if len(M) > 1 else 0
        if len(M) == 1:
            M.append([1.0] * (len(M[0]) + 1))
            r = 1
        else:
            M[r] = M[r] + [1.0] if draw(st.booleans()) else M[r][:-1]
        want = (f"{field}[{r}]", field)
    elif kind == "flat":
        d[sec][key] = [x for row in M for x in row]
    elif kind == "scalar":
        d[sec][key] = draw(st.one_of(st.floats(-5, 5), st.text(max_size=4), st.booleans()))
    elif kind == "empty":
        d[sec][key] = []
    elif kind == "empty_row":
        d[sec][key] = [[]]
    else:  # deeper
        d[sec][key] = [[[x] for x in row] for row in M]
        want = (field,)
    if field == "model.C" and kind == "add_col":
        want = ("model.C",)
    return d, want, f"{field}: {kind}"


@st.composite
def bad_system(draw) -> Case:
    """Assumption 2 and Remark 3: (C, A) unobservable, (A, B) not stabilisable, A - GC not
    Hurwitz, C rank deficient, bad observer poles."""
    d = base()
    kind = draw(st.sampled_from(["unobservable", "unstabilisable", "not_hurwitz", "rank_C",
                                 "poles"]))
    if kind == "unobservable":  # state 2 is decoupled from y when C[0][1] = 0
        a = draw(st.floats(-5, 5).filter(lambda x: abs(x) > 1e-3))
        b = draw(st.floats(-5, 5))
        d["model"]["C"] = [[a, 0, b]] if draw(st.booleans()) else [[b, 0, a]]
        return d, ("model.C",), f"C = {d['model']['C']}"
    if kind == "unstabilisable":  # mode 1 (x1) or mode 2 (x2) loses its input
        r = draw(st.integers(0, 1))
        d["model"]["B"][r] = [0, 0, 0]
        return d, ("model.B",), f"B row {r} zero"
    if kind == "not_hurwitz":
        s = draw(st.floats(-3, 0.1))  # 0.3 G is Hurwitz again
        d["observer"]["G"] = [[s * 605], [s * 1584], [s * -1551]]
        return d, ("observer.G",), f"G scaled by {s}"
    if kind == "rank_C":
        k = draw(st.floats(-3, 3).filter(lambda x: abs(x) > 1e-3))
        d["model"]["C"] = [[0, 1, 1], [0, k, k]]
        return d, ("model.C",), "C rank 1 with 2 rows"
    # poles instead of G
    del d["observer"]["G"]
    which = draw(st.sampled_from(["unstable", "count", "conj", "type", "nonfinite", "empty"]))
    poles: object
    if which == "unstable":
        poles = [-9.0, -10.0, draw(st.floats(0, 100))]
    elif which == "count":
        poles = [-9.0] * draw(st.sampled_from([1, 2, 4, 5]))
    elif which == "conj":
        poles = [-9.0, [-1.0, 2.0], [-1.0, 3.0]]
    elif which == "type":
        poles = [-9.0, draw(st.one_of(st.booleans(), st.text(max_size=3), st.just({"re": -1}),
                                      st.just([1, 2, 3]), st.just([]))), -10.0]
    elif which == "nonfinite":
        poles = [-9.0, draw(NON_FINITE), -10.0]
    else:
        poles = draw(st.sampled_from([[], "-9, -10", -9.0]))
    d["observer"]["poles"] = poles
    return d, ("observer.poles",), f"poles {which}: {poles!r}"


@st.composite
def bad_graph(draw) -> Case:
    d = base()
    g = d["graph"]
    kind = draw(st.sampled_from(["empty", "isolated", "split", "self_loop", "out_of_range",
                                 "duplicate", "weight", "edge_shape", "n", "family", "family_param",
                                 "both", "neither", "too_many"]))
    if kind == "empty":
        g["edges"] = []
        if draw(st.booleans()):
            del g["n"]
        return d, ("graph",), "no edges"
    if kind == "isolated":  # extra nodes with no edge: disconnected (Assumption 1)
        g["n"] = draw(st.integers(9, 40))
        return d, ("graph",), f"n = {g['n']} with nodes 9.. isolated"
    if kind == "split":  # only the edges inside two halves
        cut = draw(st.integers(2, 6))
        g["edges"] = [e for e in g["edges"] if (e[0] <= cut) == (e[1] <= cut)]
        return d, ("graph",), f"split at {cut}"
    if kind == "self_loop":
        k = draw(st.integers(1, 8))
        g["edges"].append([k, k])
        return d, (f"graph.edges[{len(g['edges']) - 1}]",), "self loop"
    if kind == "out_of_range":
        v = draw(st.one_of(st.integers(max_value=0), st.integers(9, 10**6)))
        g["edges"].append([1, v])
        return d, (f"graph.edges[{len(g['edges']) - 1}]",), f"node {v}"
    if kind == "duplicate":
        e = list(draw(st.sampled_from(g["edges"])))
        g["edges"].append(e[::-1] if draw(st.booleans()) else e)
        return d, ("graph.edges",), f"duplicate {e}"
    if kind == "weight":
        k = draw(st.integers(0, len(g["edges"]) - 1))
        w = draw(st.one_of(not_positive(), NON_FINITE, NOT_A_NUMBER))
        g["edges"][k] = g["edges"][k] + [w]
        return d, (f"graph.edges[{k}]",), f"weight {w!r}"
    if kind == "edge_shape":
        k = draw(st.integers(0, len(g["edges"]) - 1))
        g["edges"][k] = draw(st.sampled_from([[1], [1, 2, 3, 4], [], [1.5, 2], ["1", "2"],
                                              [True, 2]]))
        return d, (f"graph.edges[{k}]",), f"edge {g['edges'][k]!r}"
    if kind == "n":
        g["n"] = draw(st.one_of(st.integers(max_value=0), st.floats(1, 9), st.booleans(),
                                st.text(max_size=2), st.integers(MAX_AGENTS + 1, 10**12)))
        want = ("graph.n",)
        return d, want, f"n = {g['n']!r}"
    if kind == "family":
        d["graph"] = {"family": draw(st.one_of(st.sampled_from(["Ring", "torus", "", "ring "]),
                                               st.integers(), st.lists(st.just("ring"), min_size=1))),
                      "n": 8}
        return d, ("graph.family",), f"family {d['graph']['family']!r}"
    if kind == "family_param":
        fam, key, val = draw(st.sampled_from([
            ("ring_chords", "step", 1), ("ring_chords", "step", 7), ("ring_chords", "step", 2.5),
            ("ring_chords", "chords", 5), ("ring_chords", "chords", [[1, 1]]),
            ("ring_chords", "chords", [[1, 2]]), ("ring_chords", "chords", [[1, 99]]),
            ("ring_chords", "chords", [2, 6]), ("ring_chords", "chords", [[2, 6, -1.0]]),
            ("random_connected", "seed", -1), ("random_connected", "seed", 1.5),
            ("random_connected", "max_degree", 1), ("random_connected", "extra_edges", -2),
            ("ring", "step", 2), ("star", "chords", [[2, 6]]), ("path", "seed", 1),
        ]))
        d["graph"] = {"family": fam, "n": 8, key: val}
        if fam == "random_connected" and key != "seed":
            d["graph"]["seed"] = 1
        return d, (f"graph.{key}",), f"{fam} {key} = {val!r}"
    if kind == "both":
        g["family"] = "ring"
        return d, ("graph",), "edges and family"
    if kind == "neither":
        del g["edges"]
        return d, ("graph",), "no edges, no family"
    d["graph"] = {"family": draw(st.sampled_from(["ring", "complete", "random_connected"])),
                  "n": draw(st.integers(MAX_AGENTS + 1, 10**9)), "seed": 1}
    if d["graph"]["family"] != "random_connected":
        del d["graph"]["seed"]
    return d, ("graph.n",), f"{d['graph']}"


@st.composite
def bad_formation(draw) -> Case:
    d = base()
    f = d["formation"]
    kind = draw(st.sampled_from(["unsafe_h", "unsafe_h_dot", "unsafe_v", "count", "not_list",
                                 "not_str", "h_dot_wrong", "v_wrong", "infeasible", "domain",
                                 "missing"]))
    if kind == "unsafe_h":
        k = draw(st.integers(0, 2))
        f["h"][k] = draw(unsafe_expression())
        return d, (f"formation.h[{k}]", "formation.h"), f"h[{k}] = {f['h'][k][:60]!r}"
    if kind == "unsafe_h_dot":
        f["h_dot"] = list(PAPER_H_DOT)
        k = draw(st.integers(0, 2))
        f["h_dot"][k] = draw(unsafe_expression())
        return d, (f"formation.h_dot[{k}]", "formation.h_dot"), f"h_dot[{k}]"
    if kind == "unsafe_v":
        f["v"] = ["0", "0", "0"]
        k = draw(st.integers(0, 2))
        f["v"][k] = draw(unsafe_expression())
        return d, (f"formation.v[{k}]", "formation.v"), f"v[{k}]"
    if kind == "count":
        key = draw(st.sampled_from(["h", "h_dot", "v"]))
        size = draw(st.sampled_from([0, 1, 2, 4, 6]))
        f[key] = (["t"] * size)
        return d, (f"formation.{key}",), f"{key} with {size} expressions"
    if kind == "not_list":
        key = draw(st.sampled_from(["h", "h_dot", "v"]))
        f[key] = draw(st.one_of(st.just("5*cos(t)"), st.floats(-1, 1), st.booleans(),
                                st.just({"x": "t"})))
        return d, (f"formation.{key}",), f"{key} = {f[key]!r}"
    if kind == "not_str":
        k = draw(st.integers(0, 2))
        f["h"][k] = draw(st.one_of(st.floats(-1, 1), st.integers(), st.booleans(),
                                   st.lists(st.just("t"), max_size=2)))
        return d, (f"formation.h[{k}]",), f"h[{k}] = {f['h'][k]!r}"
    if kind == "h_dot_wrong":
        f["h_dot"] = list(PAPER_H_DOT)
        k = draw(st.integers(0, 2))
        f["h_dot"][k] = draw(st.sampled_from(["0", f["h"][k], "5*cos(t)", "t"]))
        return d, (f"formation.h_dot[{k}]",), f"h_dot[{k}] = {f['h_dot'][k]!r}"
    if kind == "v_wrong":  # an explicit v that does not satisfy (15)
        f["v"] = draw(st.sampled_from([["0", "0", "0"], ["1", "t", "sin(t)"],
                                       ["-0.5*cos(t + i*pi/4) - 0.5*sin(t + i*pi/4)",  # the typo
                                        "0.25*cos(t + (i-1)*pi/4) - 0.5*sin(t + (i-1)*pi/4)",
                                        "1.5*cos(t + (i-1)*pi/4) + 0.5*sin(t + (i-1)*pi/4)"]]))
        return d, ("formation.v",), f"v = {f['v']!r}"
    if kind == "infeasible":  # B loses its third input: (15) has no solution for this h
        for row in d["model"]["B"]:
            del row[2]
        return d, ("formation.h",), "B 3 x 2, infeasible h"
    if kind == "domain":  # refused while evaluating over [0, horizon]
        k = draw(st.integers(0, 2))
        f["h"][k] = draw(st.sampled_from(["sqrt(t - 1)", "log(t)", "1/(t - 1.5)", "asin(t)",
                                          "t**-1", "exp(exp(exp(t + 5)))", "(-8)**(1/3)",
                                          "sqrt(-1)", "acos(2)"]))
        return d, ("formation.h",), f"h[{k}] = {f['h'][k]!r}"
    del f["h"]
    return d, ("formation.h",), "h missing"


SECTIONS = ("model", "observer", "control", "thresholds", "graph", "formation", "initial", "run")
KNOWN = {"name", "description", *SECTIONS, "A", "B", "C", "G", "poles", "alpha", "beta", "gamma",
         "kappa", "mu_e", "mu_E", "a", "tau", "sigma", "m1", "m2", "n", "edges", "family",
         "chords", "step", "seed", "max_degree", "extra_edges", "h", "h_dot", "v", "x", "x_hat",
         "horizon", "rule", "strategy", "monitor_period", "reading_14", "record_period"}


@st.composite
def bad_structure(draw) -> Case:
    d = base()
    kind = draw(st.sampled_from(["unknown_key", "missing_section", "missing_key", "not_table"]))
    if kind == "unknown_key":
        key = draw(st.from_regex(r"[a-z][A-Za-z0-9_]{0,12}", fullmatch=True).filter(
            lambda k: k not in KNOWN))
        where = draw(st.sampled_from(("",) + SECTIONS))
        value = draw(st.one_of(st.integers(), st.text(max_size=5), st.booleans(),
                               st.lists(st.integers(), max_size=2)))
        if where:
            d[where][key] = value
            return d, (f"{where}.{key}",), f"unknown {where}.{key}"
        d[key] = value
        return d, (key,), f"unknown {key}"
    if kind == "missing_section":
        sec = draw(st.sampled_from(SECTIONS[:-1]))  # [run] is optional
        del d[sec]
        return d, (sec,), f"no [{sec}]"
    if kind == "missing_key":
        field = draw(st.sampled_from(["model.A", "model.B", "model.C", "observer.G",
                                      "control.alpha", "control.beta", "control.gamma",
                                      "control.kappa", "thresholds.mu_e", "thresholds.mu_E",
                                      "graph.edges", "formation.h", "initial.seed"]))
        sec, key = field.split(".")
        del d[sec][key]
        want = {"observer.G": ("observer",), "graph.edges": ("graph",),
                "initial.seed": ("initial",)}.get(field, (field,))
        if field == "model.A":  # without A nothing downstream can be checked either
            want = ("model.A",)
        return d, want, f"{field} missing"
    sec = draw(st.sampled_from(SECTIONS))
    d[sec] = draw(st.one_of(st.integers(), st.text(max_size=5), st.booleans(),
                            st.lists(st.integers(), min_size=1, max_size=3)))
    return d, (sec,), f"[{sec}] = {d[sec]!r}"


@st.composite
def bad_combination(draw) -> Case:
    """Two to four scalar fields broken at once: every one of them is reported (collected)."""
    fields = draw(st.lists(st.sampled_from(sorted(POSITIVE)), min_size=2, max_size=4,
                           unique=True))
    d = base()
    for field in fields:
        sec, key = field.split(".")
        d[sec][key] = draw(st.one_of(NOT_A_NUMBER, NON_FINITE))
    return d, tuple(fields), f"{fields}"


#: Parameters of the built-in rules (declared by the rules package) and refused values.
RULE_PARAMS = {"st-local": {"scan_step": st.one_of(not_positive(), NON_FINITE, st.booleans(),
                                                   st.text(max_size=3))}}


@st.composite
def bad_rule_table(draw) -> Case:
    """The [rule] table: not a table, a value that is not a scalar, a key no rule of the run
    declares, a value the rule refuses; and run.rule given together with run.strategy."""
    d = base()
    kind = draw(st.sampled_from(["not_table", "not_scalar", "both_names", "unknown_key",
                                 "bad_value"]))
    if kind == "not_table":
        d["rule"] = draw(st.one_of(st.integers(), st.text(max_size=4), st.booleans(),
                                   st.lists(st.integers(), min_size=1, max_size=2)))
        return d, ("rule",), f"rule = {d['rule']!r}"
    if kind == "both_names":
        d["run"]["rule"] = draw(st.sampled_from(["st", "et", "both"]))
        d["run"]["strategy"] = draw(st.sampled_from(["st", "et", "both", "fast"]))
        return d, ("run.rule",), f"run.rule and run.strategy: {d['run']}"
    key = draw(st.from_regex(r"[a-z][a-z0-9_]{0,10}", fullmatch=True))
    if kind == "not_scalar":
        value = draw(st.one_of(st.lists(st.floats(0, 1), max_size=3), st.just({"x": 1}),
                               st.just([[1, 2]])))
        d["rule"] = {key: value}
        return d, (f"rule.{key}",), f"rule.{key} = {value!r}"
    if kind == "unknown_key":
        assume(key != "scan_step")
        d["run"].pop("rule", None)
        d["run"]["strategy"] = draw(st.sampled_from(["st", "et", "both", "st-local"]))
        d["rule"] = {key: draw(st.one_of(st.floats(0, 1), st.integers(), st.booleans()))}
        return d, (f"rule.{key}",), f"unknown rule.{key} for {d['run']['strategy']}"
    rule = draw(st.sampled_from(sorted(RULE_PARAMS)))
    key = draw(st.sampled_from(sorted(RULE_PARAMS[rule])))
    value = draw(RULE_PARAMS[rule][key])
    d["run"].pop("strategy", None)
    d["run"]["rule"] = rule
    d["rule"] = {key: value}
    return d, (f"rule.{key}",), f"rule.{key} = {value!r} for {rule}"


BAD = st.one_of(bad_scalar(), bad_enum(), bad_matrix(), bad_system(), bad_graph(),
                bad_formation(), bad_structure(), bad_rule_table())


# ---- the tests ------------------------------------------------------------------------------

def _count(test: str) -> None:
    GENERATED[test] = GENERATED.get(test, 0) + 1


@fuzz(120)
@given(BAD)
def test_bad_scenario_file_names_its_field(case: Case):
    data, want, what = case
    path = write(to_toml(data))
    _count("single")
    expect_refusal(path, want)


@fuzz(40)
@given(bad_combination())
def test_several_bad_fields_are_all_reported(case: Case):
    data, want, what = case
    path = write(to_toml(data))
    _count("combination")
    with no_code_runs():
        with pytest.raises(ScenarioError) as info:
            load_scenario(path)
    exc = info.value
    missing = [w for w in want if not names_field(exc, (w,))]
    assert not missing, f"{missing} not named in:\n{exc}"


def _broken_toml(draw) -> str | bytes:
    lines = PAPER_TOML.splitlines()
    kind = draw(st.sampled_from(["unclosed_bracket", "unclosed_string", "duplicate_key",
                                 "bad_header", "garbage", "no_value", "bad_number", "non_utf8",
                                 "deep_nesting", "long_int", "duplicate_table", "bare_word"]))
    data_lines = [k for k, ln in enumerate(lines) if "=" in ln and not ln.startswith("#")]
    k = draw(st.sampled_from(data_lines))
    if kind == "unclosed_bracket":
        lines[k] = lines[k].rstrip("]") if lines[k].endswith("]") else lines[k] + " ["
    elif kind == "unclosed_string":
        lines[k] = lines[k].split("=")[0] + '= "abc'
    elif kind == "duplicate_key":
        lines.insert(k + 1, lines[k])
    elif kind == "bad_header":
        j = draw(st.sampled_from([m for m, ln in enumerate(lines) if ln.startswith("[")]))
        lines[j] = lines[j].rstrip("]")
    elif kind == "garbage":
        junk = draw(st.text(alphabet="=[]{}\"',.:;!@$%^&*() \t", min_size=1, max_size=12))  # no '#'
        lines.insert(k, junk + " = = ")
    elif kind == "no_value":
        lines[k] = lines[k].split("=")[0] + "="
    elif kind == "bad_number":
        lines[k] = lines[k].split("=")[0] + "= " + draw(st.sampled_from(
            ["1.2.3", "0x", "--1", "1e", "1__0", "01", ".5", "NaN", "Infinity", "1,5"]))
    elif kind == "non_utf8":
        return PAPER_TOML.encode() + b"\n# \xff\xfe\x80\n"
    elif kind == "deep_nesting":
        depth = draw(st.sampled_from([2000, 5000, 20000]))
        lines[k] = lines[k].split("=")[0] + "= " + "[" * depth + "]" * depth
    elif kind == "long_int":
        lines[k] = lines[k].split("=")[0] + "= " + "9" * draw(st.integers(4301, 6000))
    elif kind == "duplicate_table":
        lines.append("[model]")
        lines.append("A = [[1]]")
    else:
        lines[k] = lines[k].split("=")[0] + "= " + draw(st.sampled_from(
            ["yes", "none", "undefined", "sin(t)", "'''"]))
    return "\n".join(lines) + "\n"


@fuzz(60)
@given(st.data())
def test_bad_toml_syntax_names_the_file(data):
    text = _broken_toml(data.draw)
    path = write(text)
    _count("toml")
    exc = expect_refusal(path, ("toml", "source"))
    assert str(path) in str(exc)


@fuzz(60)
@given(st.integers(0, 2), unsafe_expression(), st.sampled_from(["h", "h_dot", "v"]))
def test_unsafe_expressions_never_run(k: int, text: str, key: str):
    d = base()
    if key == "h_dot":
        d["formation"]["h_dot"] = list(PAPER_H_DOT)
    if key == "v":
        d["formation"]["v"] = ["0", "0", "0"]
    d["formation"][key][k] = text
    path = write(to_toml(d))
    _count("unsafe")
    expect_refusal(path, (f"formation.{key}[{k}]", f"formation.{key}"))


def _cli(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(argv)
    return code, out.getvalue(), err.getvalue()


def _check_cli_refusal(code: int, err: str, want: tuple[str, ...]) -> None:
    assert code == 2, err
    assert "Traceback" not in err
    first = err.splitlines()[0]
    assert first.startswith("error: ") and "\n" not in first
    assert any(w in err for w in want), f"expected {want} in:\n{err}"


@fuzz(40)
@given(st.one_of(BAD, bad_formation()))
def test_cli_design_exits_2(case: Case):
    data, want, _ = case
    path = write(to_toml(data))
    _count("cli_design")
    with no_code_runs():
        code, out, err = _cli(["design", str(path)])
    _check_cli_refusal(code, err, want)


@fuzz(40)
@given(st.one_of(BAD, bad_formation()))
def test_cli_run_exits_2(case: Case):
    data, want, _ = case
    path = write(to_toml(data))
    # --horizon 0.001 overrides run.horizon: keep the cases that are still bad with it
    try:
        load_scenario(path, horizon=0.001)
    except ScenarioError:
        pass
    else:
        assume(False)
    _count("cli_run")
    out_dir = WORK / "logs"
    with no_code_runs():
        code, out, err = _cli(["run", str(path), "--transport", "inprocess", "--horizon", "0.001",
                               "--out", str(out_dir), "--no-progress"])
    _check_cli_refusal(code, err, want + ("run.monitor_period",))
    assert not out_dir.exists() or not any(out_dir.iterdir()), "a refused scenario wrote a log"


# ---- valid mutations load -------------------------------------------------------------------

@st.composite
def valid_mutation(draw) -> tuple[dict, dict]:
    d = base()
    d["formation"]["h_dot"] = list(PAPER_H_DOT)  # sympy is tested elsewhere; keep this fast
    expect: dict = {}
    if draw(st.booleans()):
        d["initial"]["seed"] = expect["seed"] = draw(st.integers(0, 2**63))
    if draw(st.booleans()):
        d["run"]["horizon"] = expect["horizon"] = draw(st.floats(1e-3, 1e4))
    if draw(st.booleans()):
        d["control"]["kappa"] = expect["kappa"] = draw(st.floats(0.1, 100))
        d["control"]["alpha"] = expect["alpha"] = draw(st.floats(0.1, 10))
    if draw(st.booleans()):
        d["thresholds"]["mu_e"] = expect["mu_e"] = draw(st.floats(0.01, 0.99))
        d["thresholds"]["mu_E"] = expect["mu_E"] = draw(st.floats(0.001, 10))
    if draw(st.booleans()):
        fam = draw(st.sampled_from(["ring", "ring_chords", "path", "star", "complete",
                                    "random_connected"]))
        n = draw(st.integers(3, 16))
        g: dict = {"family": fam, "n": n}
        if fam == "ring_chords":
            assume(n >= 4)
            g["step"] = draw(st.integers(2, n - 2))
        if fam == "random_connected":
            g["seed"] = draw(st.integers(0, 1000))
        d["graph"] = g
        expect["n_agents"] = n
    if draw(st.booleans()):
        del d["observer"]["G"]
        d["observer"]["poles"] = sorted(draw(st.lists(st.floats(-20, -1), min_size=3,
                                                       max_size=3, unique=True)))
    if draw(st.booleans()):
        key = draw(st.sampled_from(["rule", "strategy"]))  # strategy: the former name
        d["run"].pop("strategy", None)
        d["run"].pop("rule", None)
        d["run"][key] = expect["rule"] = draw(st.sampled_from(["et", "st", "st-local", "both"]))
        if expect["rule"] == "st-local" and draw(st.booleans()):
            d["rule"] = {"scan_step": draw(st.floats(1e-9, 1e-3))}
    return d, expect


@fuzz(30)
@given(valid_mutation())
def test_valid_mutations_load(case):
    data, expect = case
    path = write(to_toml(data))
    with no_code_runs():
        sc = load_scenario(path)
    for k, v in expect.items():
        assert getattr(sc, k) == v, k
    assert sc.x0.shape == (sc.n_agents, 3)
    assert dict(sc.rule_params) == data.get("rule", {})


def test_the_watch_sees_code_that_runs():
    """The proof above is not vacuous: eval, os.system and the marker are each caught."""
    for act in (lambda: eval("1 + 1"),  # noqa: S307
                lambda: os.system(f"touch {MARKER}"),
                lambda: MARKER.write_text("x"),
                lambda: os.environ.__setitem__(ENV_MARK, "1")):
        with pytest.raises(AssertionError):
            with no_code_runs():
                act()
        MARKER.unlink(missing_ok=True)
        os.environ.pop(ENV_MARK, None)


# ---- explicit regressions (bugs the fuzzing found) -------------------------------------------

def _refuse_dict(d: dict, want: str) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(d)
    assert names_field(info.value, (want,)), str(info.value)
    return info.value


@pytest.mark.parametrize("field", ["run.horizon", "control.alpha", "thresholds.mu_e",
                                   "model.A", "graph.edges", "observer.poles"])
def test_regression_int_beyond_float_range(field):
    """A TOML integer beyond the float range raised OverflowError from math.isfinite."""
    d = base()
    sec, key = field.split(".")
    if field == "model.A":
        d["model"]["A"][0][0] = HUGE
        want = "model.A[0][0]"
    elif field == "graph.edges":
        d["graph"]["edges"][0] = [1, 2, HUGE]
        want = "graph.edges[0]"
    elif field == "observer.poles":
        del d["observer"]["G"]
        d["observer"]["poles"] = [HUGE, -1, -2]
        want = "observer.poles[0]"
    else:
        d[sec][key] = HUGE
        want = field
    _refuse_dict(d, want)
    expect_refusal(write(to_toml(d)), (want,))


def test_regression_huge_chord_weight_in_family():
    """graphs.from_edges raised OverflowError for a chord weight beyond the float range."""
    d = base()
    d["graph"] = {"family": "ring_chords", "n": 8, "chords": [[2, 6, HUGE]]}
    _refuse_dict(d, "graph.chords")


def test_regression_huge_integer_literal_in_expression():
    """float() of a 400-digit literal raised OverflowError in the expression parser."""
    d = base()
    d["formation"]["h"][0] = "1" * 400 + "*t"
    _refuse_dict(d, "formation.h[0]")


def test_regression_expression_too_deep_for_sympy():
    """sympy raised RecursionError differentiating sin(sin(...(t))) 150 deep."""
    d = base()
    d["formation"]["h"][1] = "sin(" * 150 + "t" + ")" * 150
    exc = _refuse_dict(d, "formation.h[1]")
    assert "h_dot" in str(exc)


@pytest.mark.parametrize("n", [MAX_AGENTS + 1, 10**5, 10**9])
def test_regression_huge_graph_is_refused_not_allocated(n):
    """graph.n = 10**5 tried to allocate a dense 10**5 x 10**5 Laplacian (MemoryError); the
    random_connected family would loop over n**2 pairs."""
    for g in ({"n": n, "edges": [[1, 2]]}, {"family": "ring", "n": n},
              {"family": "random_connected", "n": n, "seed": 1}):
        d = base()
        d["graph"] = g
        _refuse_dict(d, "graph.n")
    d = base()
    del d["graph"]["n"]
    d["graph"]["edges"] = [[1, 2], [2, 10**7]]
    _refuse_dict(d, "graph.edges[1]")


def test_regression_unhashable_family():
    """graph.family = ["ring"] raised TypeError (unhashable list) in the family lookup."""
    d = base()
    d["graph"] = {"family": ["ring"], "n": 8}
    _refuse_dict(d, "graph.family")


@pytest.mark.parametrize("key, value", [("step", 99), ("chords", 5), ("chords", [[1, "a"]]),
                                        ("seed", -1), ("max_degree", 1)])
def test_regression_family_parameter_errors_name_the_parameter(key, value):
    """Errors of a family's parameters were reported at ``graph`` only."""
    fam = "random_connected" if key in ("seed", "max_degree") else "ring_chords"
    d = base()
    d["graph"] = {"family": fam, "n": 8, key: value}
    if fam == "random_connected" and key != "seed":
        d["graph"]["seed"] = 1
    _refuse_dict(d, f"graph.{key}")


def test_regression_observability_matrix_overflow():
    """C = [[0, 1e308, 1e308]] made the observability matrix inf and SVD raise LinAlgError."""
    d = base()
    d["model"]["C"] = [[0, 1e308, 1e308]]
    _refuse_dict(d, "model.C")


def test_regression_gc_overflow():
    d = base()
    d["observer"]["G"] = [[1e308], [-1e308], [1e308]]
    d["model"]["C"] = [[0, 10, 10]]
    _refuse_dict(d, "observer.G")


@pytest.mark.parametrize("field", ["run.monitor_period", "run.record_period", "run.horizon"])
def test_regression_periods_below_clock_resolution(field):
    """monitor_period = 1e-300 rounded to 0 ns and the ET loop divided by zero."""
    d = base()
    d["run"][field.split(".")[1]] = 1e-300
    _refuse_dict(d, field)


@pytest.mark.parametrize("text, field", [
    ("x = " + "1" * 5000, "toml"),                     # ValueError: int string conversion limit
    ("x = " + "[" * 5000 + "]" * 5000, "toml"),        # RecursionError in tomllib
])
def test_regression_toml_parser_errors_are_scenario_errors(text, field):
    expect_refusal(write(text), (field,))


@pytest.mark.parametrize("key, value", [("alpha", 1e300), ("alpha", 1e-300), ("beta", 1e-300),
                                        ("gamma", 1e-300), ("gamma", 1e300)])
def test_regression_riccati_failure_is_a_scenario_error(key, value):
    """Extreme but positive alpha, beta, gamma load, and (32) has no finite solution: design
    raised LinAlgError and the CLI printed a traceback."""
    d = base()
    d["control"][key] = value
    path = write(to_toml(d))
    code, out, err = _cli(["design", str(path)])
    _check_cli_refusal(code, err, (f"control.{key}",))
    code, out, err = _cli(["run", str(path), "--transport", "inprocess", "--horizon", "0.001",
                           "--out", str(WORK / "logs"), "--no-progress"])
    _check_cli_refusal(code, err, (f"control.{key}",))


def test_regression_huge_tau_does_not_overflow_the_design_report():
    """thresholds.tau = 1e300 raised OverflowError in the m1 range check ((1 - tau) ** 2)."""
    d = base()
    d["thresholds"]["tau"] = 1e300
    path = write(to_toml(d))
    code, out, err = _cli(["design", str(path)])
    assert code == 0, err
    assert "m1 range" in out


@pytest.mark.parametrize("horizon", [1000.0, 1e4])
def test_regression_long_horizon_is_not_refused(horizon):
    """The paper scenario with run.horizon = 1000 (<= the 1e4 allowed) was refused: the central
    difference step grew like t, and its truncation error was taken for a wrong h_dot."""
    d = base()
    d["run"]["horizon"] = horizon
    assert scenario_from_dict(d).horizon == horizon


def test_regression_fast_formation_is_not_refused():
    d = base()
    d["formation"]["h"] = ["5*cos(300*t)", "t**2", "sin(30*t)*t"]
    scenario_from_dict(d)
    d["formation"]["h_dot"] = ["-1500*sin(300*t)", "2*t", "0"]  # a wrong one still is refused
    _refuse_dict(d, "formation.h_dot[2]")


def test_regression_h_dot_evaluation_error_names_h_dot():
    """An explicit h_dot that cannot be evaluated was reported at formation.h."""
    d = base()
    d["formation"]["h_dot"] = list(PAPER_H_DOT)
    d["formation"]["h_dot"][2] = "9**9**9"
    exc = _refuse_dict(d, "formation.h_dot")
    assert not any(f == "formation.h" for f, _, _ in exc.problems), str(exc)


# ---- what the refusals covered -----------------------------------------------------------------

#: Every table of a scenario file, its top level (name, description, unknown keys) and the file
#: itself (toml). A field names its table by its first component (``graph.edges[3]`` -> graph).
TABLES = ("(top level)", *SECTIONS, "rule", "toml")


def _table(field: str) -> str:
    first = re.split(r"[.\[]", field, maxsplit=1)[0]
    return first if first in TABLES else "(top level)"


def test_the_oracle_is_not_vacuous():
    """expect_refusal fails for a file that loads, and for a refusal that names another field."""
    good = write(to_toml(base()))
    with pytest.raises(pytest.fail.Exception, match="DID NOT RAISE"):
        expect_refusal(good, ("model.A",))
    d = base()
    d["control"]["alpha"] = -1.0
    with pytest.raises(AssertionError, match="expected a problem at"):
        expect_refusal(write(to_toml(d)), ("control.beta",))
    assert _table("graph.edges[3]") == "graph" and _table("observer.poles[1]") == "observer"
    assert _table("rule.scan_step") == "rule" and _table("description") == "(top level)"


def test_every_table_was_named():
    """Runs last of the fuzzing in this file; skipped when only part of the file was selected.
    The refusals of the run (each through expect_refusal) named a field of every table."""
    needed = {"single", "combination", "toml", "unsafe", "cli_design", "cli_run"}
    if not needed <= set(GENERATED):
        pytest.skip(f"only {sorted(GENERATED)} ran")
    reached = {_table(f) for f in NAMED}
    print(f"bad scenario files: {GENERATED}; tables named: {sorted(reached)}")
    missing = [t for t in TABLES if t not in reached]
    assert not missing, f"no refusal named a field of {missing}; named: {sorted(NAMED)}"


# ---- the checker of tests/conftest.py that nothing is left behind -------------------------------

def _gone(pid: int, timeout: float = 5.0) -> bool:
    import time

    from conftest import _stat

    end = time.monotonic() + timeout
    while time.monotonic() < end:
        st = _stat(pid)
        if st is None or st[1] == "Z":
            return True
        time.sleep(0.02)
    return False


def test_leftovers_sees_a_child_until_it_is_killed():
    import subprocess

    from conftest import leftovers

    def is_sleep(cmd: str) -> bool:
        return cmd == "sleep 31.5"

    p = subprocess.Popen(["sleep", "31.5"])
    try:
        assert [ln for ln in leftovers(match=is_sleep) if f"process {p.pid}:" in ln]
    finally:
        p.kill()
        p.wait()
    assert not [ln for ln in leftovers(match=is_sleep) if f"process {p.pid}:" in ln]


def test_leftovers_sees_an_orphan_by_the_session_token():
    """A grandchild whose parent exited is re-parented away from pytest; the token finds it."""
    import subprocess

    from conftest import descendants, leftovers

    out = subprocess.run(["sh", "-c", "sleep 31.6 >/dev/null 2>&1 & echo $!"],
                         capture_output=True, text=True, check=True)
    pid = int(out.stdout.strip())
    try:
        assert pid not in descendants()  # sh has exited: the sleep is re-parented
        assert [ln for ln in leftovers(match=lambda c: c == "sleep 31.6")
                if f"process {pid}:" in ln]
    finally:
        os.kill(pid, 9)  # we started it
    assert _gone(pid)
    assert not [ln for ln in leftovers(match=lambda c: c == "sleep 31.6") if f"process {pid}:" in ln]


def test_leftovers_sees_listening_sockets_here_and_in_children():
    import socket
    import subprocess

    from conftest import leftovers

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    port = s.getsockname()[1]
    try:
        assert [ln for ln in leftovers() if f"127.0.0.1:{port} " in ln and str(os.getpid()) in ln]
    finally:
        s.close()
    assert not [ln for ln in leftovers() if f"127.0.0.1:{port} " in ln]

    child = subprocess.Popen(
        [sys.executable, "-c", "import socket, sys, time; s = socket.socket(); "
         "s.bind(('127.0.0.1', 0)); s.listen(); print(s.getsockname()[1], flush=True); "
         "time.sleep(30)"], stdout=subprocess.PIPE, text=True)
    try:
        cport = int(child.stdout.readline())
        assert [ln for ln in leftovers() if f"127.0.0.1:{cport} " in ln and f"pid {child.pid}" in ln]
    finally:
        child.kill()
        child.wait()
        child.stdout.close()
    assert not [ln for ln in leftovers() if f"127.0.0.1:{cport} " in ln]


def test_leftovers_knows_an_agent_command_line():
    from conftest import is_project_process

    assert is_project_process("/tmp/venv/bin/python -m agent --connect tcp/127.0.0.1:7447 --run r --id 1")
    assert is_project_process("python -m orchestrator run --transport zenoh")
    assert not is_project_process("sleep 30")
    assert not is_project_process("/usr/bin/python -m pytest tests")


def test_session_with_a_leftover_agent_fails_and_the_agent_is_killed(tmp_path):
    """A pytest session (in a subprocess, with this conftest as a plugin) whose test leaves a
    process with "-m agent" in its command line exits 1, names it, and kills it."""
    import subprocess

    from conftest import _stat

    (tmp_path / "test_leak.py").write_text(
        "import subprocess, sys\n"
        "def test_leak():\n"
        "    p = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(30)', '-m', 'agent'])\n"
        "    print('LEAKED', p.pid)\n"
        "def test_clean():\n"
        "    pass\n")
    # no plugin but the conftest: the sessions need none, and hypothesis alone takes 1.4 s of
    # CPU to import in each
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parent),
           "FORMATION_COSIM_LEFTOVER_GRACE": "0.3", "PYTEST_DISABLE_PLUGIN_AUTOLOAD": "1"}
    base_cmd = [sys.executable, "-m", "pytest", "-q", "-s", "-p", "conftest", "-p", "no:cacheprovider",
                "--rootdir", str(tmp_path), str(tmp_path / "test_leak.py")]
    clean = subprocess.run(base_cmd + ["-k", "clean"], capture_output=True, text=True, env=env,
                           cwd=tmp_path, timeout=120)
    assert clean.returncode == 0, clean.stdout + clean.stderr
    leak = subprocess.run(base_cmd + ["-k", "leak"], capture_output=True, text=True, env=env,
                          cwd=tmp_path, timeout=120)
    out = leak.stdout + leak.stderr
    assert leak.returncode == 1, out
    pid = int(out.split("LEAKED", 1)[1].split()[0])
    assert "LEFT BEHIND" in out and f"process {pid}:" in out and "-m agent" in out
    assert _gone(pid), "the leftover was not killed"
    assert _stat(pid) is None or _stat(pid)[1] == "Z"
