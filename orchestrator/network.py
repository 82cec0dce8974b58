"""The network between the agents, in virtual time: delay, bandwidth, loss and outages per link.

A scenario's ``[network]`` table (docs/network.md) becomes a `NetworkSpec` (validated, every
problem named with its field); a run turns it into a `Network`, which decides for each message
put on a directed link i -> j when it arrives, or that it does not. The agents never see the
model: the orchestrator tells them when to answer and what to apply (see
`orchestrator.netloop`), and messages still travel agent to agent.

Every draw of a message is a block of four 64-bit outputs of Philox keyed by (seed, sender,
receiver) at counter = the message's index on its link: the k-th message of a link gets the same
draws however the run interleaves links, so both transports give the same log. With
``bandwidth`` a link sends one message at a time (FIFO): a message starts when the link is free,
takes size / bandwidth, then travels for its delay.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from statistics import NormalDist
from typing import Any, Iterable

import numpy as np

from agent.records import FATE_DELIVERED, FATE_LOST, FATE_OUTAGE
from agent.units import NS

from .validate import Problems, integer, is_number, real


DELAY_DISTS = ("uniform", "exponential", "lognormal")
_DELAY_KEYS = {"uniform": ("low", "high"), "exponential": ("mean",), "lognormal": ("median", "sigma")}
_GILBERT_KEYS = ("p_good_bad", "p_bad_good", "loss_good", "loss_bad")
_LINK_KEYS = ("delay", "bandwidth", "loss")
NETWORK_KEYS = (*_LINK_KEYS, "outages", "link", "seed", "reply_timeout", "retries")

#: The reply timeout when the table gives none: this many nominal round trips, at least 1 ms.
TIMEOUT_ROUND_TRIPS = 4
_NOMINAL_BYTES = 100
_PHI_INV = NormalDist().inv_cdf
_U53 = 2.0 ** -53


# --------------------------------------------------------------------------- the specification
@dataclass(frozen=True)
class Delay:
    """A link's delay in seconds: ``base`` plus a constant ``value`` or a draw from ``dist``."""

    base: float = 0.0
    value: float = 0.0
    dist: str = ""               # "", "uniform", "exponential", "lognormal"
    low: float = 0.0
    high: float = 0.0
    mean: float = 0.0
    median: float = 0.0
    sigma: float = 0.0

    def seconds(self, u: float) -> float:
        """The delay for a uniform draw u in [0, 1)."""
        if self.dist == "uniform":
            return self.base + self.low + u * (self.high - self.low)
        if self.dist == "exponential":
            return self.base - self.mean * math.log1p(-u)
        if self.dist == "lognormal":
            return self.base + self.median * math.exp(self.sigma * _PHI_INV(min(max(u, 1e-300), 1 - 1e-16)))
        return self.base + self.value

    @property
    def nominal(self) -> float:
        """A typical value (the mean; for the lognormal its mean too), for the default timeout."""
        if self.dist == "uniform":
            return self.base + (self.low + self.high) / 2
        if self.dist == "exponential":
            return self.base + self.mean
        if self.dist == "lognormal":
            return self.base + self.median * math.exp(self.sigma ** 2 / 2)
        return self.base + self.value

    @property
    def is_zero(self) -> bool:
        return self.nominal == 0.0

    def to_toml(self) -> float | dict:
        if not self.dist:
            return self.value if self.base == 0 else {"base": self.base, "value": self.value}
        out: dict[str, Any] = {"dist": self.dist}
        out.update({k: getattr(self, k) for k in _DELAY_KEYS[self.dist]})
        if self.base:
            out["base"] = self.base
        return out


@dataclass(frozen=True)
class Loss:
    """Bernoulli loss ``p``, or a Gilbert-Elliott chain per link (``gilbert``)."""

    p: float = 0.0
    gilbert: bool = False
    p_good_bad: float = 0.0
    p_bad_good: float = 1.0
    loss_good: float = 0.0
    loss_bad: float = 1.0

    @property
    def is_zero(self) -> bool:
        return (self.loss_good == 0 and (self.loss_bad == 0 or self.p_good_bad == 0)) if self.gilbert \
            else self.p == 0

    @property
    def stationary(self) -> float:
        """The long-run fraction of messages lost."""
        if not self.gilbert:
            return self.p
        s = self.p_good_bad + self.p_bad_good
        bad = self.p_good_bad / s if s > 0 else 0.0
        return bad * self.loss_bad + (1 - bad) * self.loss_good

    def to_toml(self) -> float | dict:
        if not self.gilbert:
            return self.p
        return {"model": "gilbert", **{k: getattr(self, k) for k in _GILBERT_KEYS}}


@dataclass(frozen=True)
class LinkSpec:
    """What one directed link does to a message."""

    delay: Delay = Delay()
    bandwidth: float | None = None   # bytes/s; None: no serialisation time
    loss: Loss = Loss()

    @property
    def is_ideal(self) -> bool:
        return self.delay.is_zero and self.bandwidth is None and self.loss.is_zero

    def nominal_one_way(self) -> float:
        tx = _NOMINAL_BYTES / self.bandwidth if self.bandwidth else 0.0
        return self.delay.nominal + tx


@dataclass(frozen=True)
class Outage:
    """Every message on a link of ``agents`` (both of a pair: that link, both ways; one: all of
    that agent's links) that is under way at some instant of [from, to) is lost."""

    agents: tuple[int, ...]
    from_ns: int
    to_ns: int

    def covers(self, i: int, j: int) -> bool:
        return (i in self.agents and j in self.agents) if len(self.agents) == 2 else \
            self.agents[0] in (i, j)


@dataclass(frozen=True)
class NetworkSpec:
    """A validated ``[network]`` table. ``links`` are the overrides, in file order:
    ``(agents, partial LinkSpec fields)``; a pair overrides that link, one agent all its links,
    and a pair wins over an agent."""

    default: LinkSpec = LinkSpec()
    links: tuple[tuple[tuple[int, ...], dict], ...] = ()
    outages: tuple[Outage, ...] = ()
    seed: int = 0
    reply_timeout_ns: int | None = None   # None: the default (`reply_timeout`)
    retries: int = 0
    raw: dict = field(default_factory=dict, compare=False, repr=False)

    def link(self, i: int, j: int) -> LinkSpec:
        """The spec of the directed link i -> j."""
        spec = self.default
        for agents, fields_ in sorted(self.links, key=lambda e: len(e[0])):  # agents, then pairs
            if (len(agents) == 2 and set(agents) == {i, j}) or (len(agents) == 1 and agents[0] in (i, j)):
                spec = replace(spec, **fields_)
        return spec

    def is_ideal(self, pairs: Iterable[tuple[int, int]]) -> bool:
        """Whether no message is ever late or lost: the run is then the one without a network."""
        return not self.outages and all(self.link(i, j).is_ideal for i, j in pairs)

    def reply_timeout(self, pairs: Iterable[tuple[int, int]]) -> int:
        """The ST reply timeout in ns: the table's, or `TIMEOUT_ROUND_TRIPS` nominal round trips
        of the slowest link (at least 1 ms)."""
        if self.reply_timeout_ns is not None:
            return self.reply_timeout_ns
        worst = max((self.link(i, j).nominal_one_way() for i, j in pairs), default=0.0)
        return max(1_000_000, int(round(TIMEOUT_ROUND_TRIPS * 2 * worst * NS)))

    def to_dict(self) -> dict:
        return dict(self.raw)


# --------------------------------------------------------------------------- reading the table
def _prob(p: Problems, name: str, v: object) -> float | None:
    x = real(p, name, v)
    if x is not None and not 0 <= x <= 1:
        p.add(name, v, "expected a probability in [0, 1]")
        return None
    return x


def _seconds(p: Problems, name: str, v: object, positive: bool = False) -> float | None:
    x = real(p, name, v)
    if x is None:
        return None
    if x < 0 or (positive and x == 0):
        p.add(name, v, "expected seconds > 0" if positive else "expected seconds >= 0")
        return None
    return x


def _read_delay(p: Problems, name: str, v: object) -> Delay | None:
    if is_number(v):
        x = _seconds(p, name, v)
        return None if x is None else Delay(value=x)
    if not isinstance(v, dict):
        p.add(name, v, "expected seconds, or a table {dist = \"uniform\" | \"exponential\" | "
                       "\"lognormal\", ...}")
        return None
    dist = v.get("dist")
    if dist is None and "value" in v:  # {base, value}
        dist = ""
    if dist not in (*DELAY_DISTS, ""):
        p.add(f"{name}.dist", dist, "expected one of uniform, exponential, lognormal")
        return None
    keys = _DELAY_KEYS.get(dist, ("value",))
    for k in v:
        if k not in (*keys, "dist", "base"):
            p.add(f"{name}.{k}", v[k], f"unknown key; expected {', '.join((*keys, 'base'))}")
    base = _seconds(p, f"{name}.base", v.get("base", 0.0))
    got: dict[str, float] = {}
    for k in keys:
        if k not in v:
            p.add(f"{name}.{k}", None, f"missing; a {dist or 'constant'} delay needs {', '.join(keys)}")
            continue
        x = real(p, f"{name}.{k}", v[k]) if k == "sigma" else _seconds(p, f"{name}.{k}", v[k],
                                                                      positive=k in ("mean", "median"))
        if x is not None:
            if k == "sigma" and x < 0:
                p.add(f"{name}.sigma", v[k], "expected a number >= 0")
                continue
            got[k] = x
    if len(got) < len(keys) or base is None:
        return None
    if dist == "uniform" and got["high"] < got["low"]:
        p.add(f"{name}.high", v["high"], f"expected high >= low = {v['low']}")
        return None
    return Delay(base=base, dist=dist, **got)


def _read_loss(p: Problems, name: str, v: object) -> Loss | None:
    if is_number(v):
        x = _prob(p, name, v)
        return None if x is None else Loss(p=x)
    if not isinstance(v, dict) or v.get("model") != "gilbert":
        p.add(name, v, 'expected a probability, or a table {model = "gilbert", p_good_bad, '
                       'p_bad_good, loss_good, loss_bad}')
        return None
    got = {}
    for k in v:
        if k not in (*_GILBERT_KEYS, "model"):
            p.add(f"{name}.{k}", v[k], f"unknown key; expected {', '.join(_GILBERT_KEYS)}")
    for k in _GILBERT_KEYS:
        if k not in v:
            p.add(f"{name}.{k}", None, "missing")
            continue
        x = _prob(p, f"{name}.{k}", v[k])
        if x is not None:
            got[k] = x
    if len(got) < len(_GILBERT_KEYS):
        return None
    return Loss(gilbert=True, **got)


def _read_link_fields(p: Problems, where: str, t: dict) -> dict:
    out: dict[str, Any] = {}
    if "delay" in t:
        d = _read_delay(p, f"{where}delay", t["delay"])
        if d is not None:
            out["delay"] = d
    if "bandwidth" in t:
        b = real(p, f"{where}bandwidth", t["bandwidth"], positive=True)
        if b is not None:
            out["bandwidth"] = b
    if "loss" in t:
        loss = _read_loss(p, f"{where}loss", t["loss"])
        if loss is not None:
            out["loss"] = loss
    return out


def _agents(p: Problems, name: str, v: object, n_agents: int | None, pair: bool) -> tuple[int, ...] | None:
    if pair:
        ok = isinstance(v, list) and len(v) == 2 and all(type(a) is int for a in v) and v[0] != v[1]
        if not ok:
            p.add(name, v, "expected two different agent ids [i, j]")
            return None
        ids = tuple(v)  # type: ignore[arg-type]
    else:
        if type(v) is not int:
            p.add(name, v, "expected an agent id")
            return None
        ids = (v,)
    if n_agents is not None and any(not 1 <= a <= n_agents for a in ids):
        p.add(name, v, f"expected agent ids in 1..{n_agents}")
        return None
    return ids


def _selector(p: Problems, where: str, t: dict, key_pair: str, n_agents: int | None) -> tuple[int, ...] | None:
    has_pair, has_agent = key_pair in t, "agent" in t
    if has_pair == has_agent:
        p.add(where.rstrip("."), t, f"expected exactly one of {key_pair} = [i, j] or agent = i")
        return None
    if has_pair:
        return _agents(p, f"{where}{key_pair}", t[key_pair], n_agents, pair=True)
    return _agents(p, f"{where}agent", t["agent"], n_agents, pair=False)


def _entries(p: Problems, t: dict, key: str, expected: str, allowed: tuple[str, ...],
             allowed_text: str) -> list[tuple[str, dict]]:
    """The tables of the list ``network.<key>``, each with its field prefix; every unknown key
    of one, and a value that is not such a list, is a problem."""
    entries = t.get(key, [])
    if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
        p.add(f"network.{key}", entries, expected)
        return []
    out = []
    for k, e in enumerate(entries):
        where = f"network.{key}[{k}]."
        for name in e:
            if name not in allowed:
                p.add(f"{where}{name}", e[name], f"unknown key; {allowed_text}")
        out.append((where, e))
    return out


def read_network(p: Problems, t: object, default_seed: int | None, n_agents: int | None,
                 horizon: float | None = None) -> NetworkSpec | None:
    """The ``[network]`` table, or None when the scenario has none."""
    if t is None:
        return None
    if not isinstance(t, dict):
        p.add("network", t, "expected a table [network]")
        return None
    for k in t:
        if k not in NETWORK_KEYS:
            p.add(f"network.{k}", t[k], f"unknown key; expected one of {', '.join(NETWORK_KEYS)}")
    base = _read_link_fields(p, "network.", t)
    links = []
    for where, e in _entries(p, t, "link", "expected [[network.link]] tables",
                             (*_LINK_KEYS, "between", "agent"),
                             f"expected between or agent, and {', '.join(_LINK_KEYS)}"):
        agents = _selector(p, where, e, "between", n_agents)
        fields_ = _read_link_fields(p, where, e)
        if not fields_ and not any(k in e for k in _LINK_KEYS):
            p.add(where.rstrip("."), e, f"expected at least one of {', '.join(_LINK_KEYS)}")
        if agents is not None:
            links.append((agents, fields_))
    outages = []
    for where, o in _entries(p, t, "outages", "expected a list of {link = [i, j] | agent = i, from, to}",
                             ("link", "agent", "from", "to"), "expected link or agent, from, to"):
        agents = _selector(p, where, o, "link", n_agents)
        t0 = _seconds(p, f"{where}from", o.get("from")) if "from" in o else None
        t1 = _seconds(p, f"{where}to", o.get("to")) if "to" in o else None
        for key in ("from", "to"):
            if key not in o:
                p.add(f"{where}{key}", None, "missing; an outage needs from and to (seconds)")
        if t0 is not None and t1 is not None and t1 <= t0:
            p.add(f"{where}to", o["to"], f"expected to > from = {o['from']}")
            continue
        if agents is not None and t0 is not None and t1 is not None:
            outages.append(Outage(agents, int(round(t0 * NS)), int(round(t1 * NS))))
    seed = t.get("seed", default_seed if default_seed is not None else 0)
    seed_ok = integer(p, "network.seed", seed)
    timeout = None
    if "reply_timeout" in t:
        x = _seconds(p, "network.reply_timeout", t["reply_timeout"], positive=True)
        timeout = None if x is None else max(1, int(round(x * NS)))
    retries = integer(p, "network.retries", t.get("retries", 0))
    if p:
        return None
    return NetworkSpec(LinkSpec(**base), tuple(links), tuple(outages), int(seed_ok or 0), timeout,
                       int(retries or 0), raw=dict(t))


# --------------------------------------------------------------------------- the model of a run
@dataclass(frozen=True, slots=True)
class Transit:
    """What became of one message: its arrival instant (-1 when it did not arrive) and fate."""

    arrival_ns: int
    fate: str
    index: int          # its index on its link


class _Link:
    __slots__ = ("spec", "bg", "count", "free_ns", "bad", "outages", "draws", "pos", "delay_ns",
                 "p_loss")

    def __init__(self, spec: LinkSpec, key: tuple[int, int], outages: list[Outage]) -> None:
        self.spec = spec
        self.bg = np.random.Philox(key=np.array(key, dtype=np.uint64))
        self.count = 0
        self.free_ns = 0           # when the link has sent everything queued
        self.bad = False           # Gilbert-Elliott state
        self.outages = outages
        self.draws: list[float] = []   # the uniforms of the next messages, four a message
        self.pos = 0                   # the next message's first uniform in ``draws``
        d = spec.delay                 # a constant delay, in ns (None: drawn)
        self.delay_ns = int(round(d.seconds(0.0) * NS)) if not d.dist else None
        self.p_loss = None if spec.loss.gilbert else spec.loss.p   # Bernoulli loss, or None


#: Messages whose draws a link takes from its generator at once: Philox's outputs are a stream,
#: so a block of 4 * _BLOCK outputs is the same as _BLOCK blocks of four, at one call's cost.
_BLOCK = 256


def philox_block(seed: int, sender: int, receiver: int, index: int) -> np.ndarray:
    """The four 64-bit outputs message ``index`` of link sender -> receiver draws from (the
    counter-based definition; `Network.send` takes them in sequence, which is the same)."""
    bg = np.random.Philox(key=np.array(_key(seed, sender, receiver), dtype=np.uint64))
    bg.advance(index)
    return bg.random_raw(4)


def _key(seed: int, sender: int, receiver: int) -> tuple[int, int]:
    return (seed % (1 << 64), ((sender & 0xFFFFFFFF) << 32) | (receiver & 0xFFFFFFFF))


class Network:
    """The links of one run; `send` decides each message's fate, in the order of virtual time."""

    def __init__(self, spec: NetworkSpec) -> None:
        self.spec = spec
        self._links: dict[tuple[int, int], _Link] = {}

    def _link(self, i: int, j: int) -> _Link:
        link = self._links.get((i, j))
        if link is None:
            link = self._links[i, j] = _Link(self.spec.link(i, j), _key(self.spec.seed, i, j),
                                             [o for o in self.spec.outages if o.covers(i, j)])
        return link

    def send(self, t_ns: int, sender: int, receiver: int, nbytes: int) -> Transit:
        """Put a message of ``nbytes`` on link sender -> receiver at ``t_ns``."""
        return Transit(*self.fate(t_ns, sender, receiver, nbytes))

    def fate(self, t_ns: int, sender: int, receiver: int, nbytes: int) -> tuple[int, str, int]:
        """`send`, as the tuple (arrival_ns, fate, index) of its `Transit`."""
        link = self._links.get((sender, receiver)) or self._link(sender, receiver)
        k = link.count
        link.count = k + 1
        p = link.pos
        draws = link.draws
        if p == len(draws):   # u = (r >> 11) 2^-53, exact in float64 as in Python
            draws = link.draws = ((link.bg.random_raw(4 * _BLOCK) >> 11) * _U53).tolist()
            p = 0
        link.pos = p + 4
        u_loss = draws[p + 1]
        spec = link.spec
        start = t_ns
        if spec.bandwidth is not None:
            start = max(t_ns, link.free_ns)
            link.free_ns = start + int(round(nbytes / spec.bandwidth * NS))
            start = link.free_ns
        delay_ns = link.delay_ns
        arrival = start + (delay_ns if delay_ns is not None
                           else int(round(spec.delay.seconds(draws[p]) * NS)))
        p_loss = link.p_loss
        if p_loss is not None:
            lost = u_loss < p_loss
        else:
            loss = spec.loss
            u_state = draws[p + 2]
            link.bad = (u_state >= loss.p_bad_good) if link.bad else (u_state < loss.p_good_bad)
            lost = u_loss < (loss.loss_bad if link.bad else loss.loss_good)
        if link.outages:
            for o in link.outages:
                if t_ns < o.to_ns and arrival >= o.from_ns:
                    return -1, FATE_OUTAGE, k
        if lost:
            return -1, FATE_LOST, k
        return arrival, FATE_DELIVERED, k
