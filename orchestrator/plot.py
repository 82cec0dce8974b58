"""PNG figures of one run, or of two runs overlaid, from their MCAP logs.

Matplotlib's object API on the Agg canvas (no pyplot, no global state), so figures can be made
from tests and threads. Figures (`FIGURES`, name -> size in inches at `DPI`):

- ``formation_error``: z_i = x_hat_i - h_i, its three components for every agent, over the whole
  run and zoomed on the last 0.1 s (the paper's Figures 2 and 4: 3 rows x 2 columns);
- ``measurement_error``: ||e_i|| = ||p_i(t_k) - p_i(t)|| on the recording grid, whole run and
  tail (the paper's Figures 3 and 5);
- ``formation_spread``: D(t) = max_ij ||z_i - z_j|| with the 5 % of D(0) level and settling time;
- ``triggers``: raster of the trigger instants of every agent, coloured by condition;
- ``messages``: cumulative messages sent per agent, and in total, over time;
- ``inter_event``: histogram of inter-event times by the condition that ended them;
- ``formation_shape``: the agents' positions (x_i1, x_i2) about their centroid at a few
  instants against the reference h_i, and the paths of x_i - h_i in the plane.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from agent.records import NS

from .logread import Log
from .runlog import RunLog, load_run

DPI = 100
FIGURES: dict[str, tuple[float, float]] = {
    "formation_error": (12.0, 9.0),
    "measurement_error": (12.0, 4.5),
    "formation_spread": (9.0, 4.5),
    "triggers": (12.0, 6.0),
    "messages": (12.0, 4.5),
    "inter_event": (9.0, 4.5),
    "formation_shape": (15.0, 6.0),
    "network": (9.6, 6.4),
}
#: Pixel size (width, height) of each figure.
PIXELS = {k: (int(round(w * DPI)), int(round(h * DPI))) for k, (w, h) in FIGURES.items()}
LINESTYLES = ("-", "--")
COND_COLOURS = {"13": "tab:blue", "14": "tab:orange", "55": "tab:green", "58": "tab:red",
                "init": "black"}
UNIT = "(units of x)"


@dataclass
class RunData:
    """What the figures need from one log, as arrays (views of its `RunLog`, ``log``)."""

    label: str
    path: Path
    rule: str | None
    horizon: float
    n: int
    conditions: list[str]
    t: np.ndarray                      # recording grid, s
    x: np.ndarray                      # (N, T, n)
    x_hat: np.ndarray
    z: np.ndarray
    e_norm: np.ndarray                 # (N, T)
    D: np.ndarray                      # (T,)
    events: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)  # t (s), condition
    sent: dict[int, np.ndarray] = field(default_factory=dict)                        # t (s) of each message
    settling: dict = field(default_factory=dict)
    log: RunLog | None = None


def load(path: str | Path | Log | RunLog, label: str | None = None) -> RunData:
    """A log's telemetry, events and message instants for the figures (`load_run`)."""
    from .errors import LogError

    r = path if isinstance(path, RunLog) else load_run(path)
    n = r.n_agents
    if n == 0:
        raise LogError(f"{r.path}: no agents in the log")
    if r.t.size == 0:
        raise LogError(f"{r.path}: no telemetry (/agent_<i>/state, /formation) to plot")
    ev, msg = r.events, r.messages
    ev_t = ev["t_ns"] / NS
    sent_t = msg["t_ns"] / NS
    return RunData(
        label=label or str(r.rule or r.path.stem), path=r.path, rule=r.rule,
        horizon=float(r.horizon or r.t[-1]), n=n, conditions=list(r.conditions), t=r.t,
        x=r.x, x_hat=r.x_hat, z=r.z, e_norm=r.e_norm, D=r.D,
        events={i: (ev_t[sel], ev["condition"][sel].astype(object))
                for i in range(1, n + 1) for sel in [ev["agent"] == i]},
        sent={i: sent_t[msg["sender"] == i] for i in range(1, n + 1)},
        settling=r.settling, log=r,
    )


# ---------------------------------------------------------------------- helpers
def _figure(name: str):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=FIGURES[name], dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _agent_colours(n: int) -> list:
    from matplotlib import colormaps

    if n <= 10:
        cmap = colormaps["tab10"]
        return [cmap(k) for k in range(n)]
    cmap = colormaps["viridis"]
    return [cmap(k / max(1, n - 1)) for k in range(n)]


def _tail(runs: Sequence[RunData]) -> tuple[float, float]:
    h = max(r.horizon for r in runs)
    return max(0.0, h - min(0.1, h / 2)), h


def _title(runs: Sequence[RunData], styles: bool = True) -> str:
    """Which run is which: "et (-)  vs  st (--)" when the runs are told apart by line style."""
    if len(runs) == 1:
        return f"{runs[0].label}: {runs[0].path.name}"
    return "  vs  ".join(f"{r.label} ({LINESTYLES[k]})" if styles else r.label for k, r in enumerate(runs))


def _legends(ax, runs: Sequence[RunData], n: int, colours: list) -> None:
    from matplotlib.lines import Line2D

    if n <= 10:
        handles = [Line2D([], [], color=colours[i], label=f"agent {i + 1}") for i in range(n)]
        leg = ax.legend(handles=handles, fontsize=7, loc="upper right", ncol=2)
        if len(runs) > 1:
            ax.add_artist(leg)
    if len(runs) > 1:
        ax.legend(handles=[Line2D([], [], color="0.3", ls=LINESTYLES[k], label=r.label)
                           for k, r in enumerate(runs)], fontsize=7, loc="lower right")


def _save(fig, out: Path, name: str, prefix: str = "") -> Path:
    path = out / f"{prefix}{name}.png"
    fig.savefig(path, dpi=DPI)
    return path


# ---------------------------------------------------------------------- figures
def formation_error(runs: Sequence[RunData]):
    """z_i1..z_i3 of every agent: whole run (left) and the tail (right)."""
    fig = _figure("formation_error")
    n = max(r.n for r in runs)
    colours = _agent_colours(n)
    lo, hi = _tail(runs)
    dims = min(3, min(r.z.shape[2] for r in runs))
    axes = fig.subplots(dims, 2, squeeze=False)
    for d in range(dims):
        for k, r in enumerate(runs):
            m = (r.t >= lo - 1e-12) & (r.t <= hi + 1e-12)
            for i in range(r.n):
                axes[d, 0].plot(r.t, r.z[i, :, d], color=colours[i], ls=LINESTYLES[k], lw=0.9)
                axes[d, 1].plot(r.t[m], r.z[i, m, d], color=colours[i], ls=LINESTYLES[k], lw=0.9)
        axes[d, 0].set_ylabel(f"z_i{d + 1} {UNIT}")
        axes[d, 0].set_xlim(0, max(r.horizon for r in runs))
        axes[d, 1].set_xlim(lo, hi)
        for c in (0, 1):
            axes[d, c].grid(alpha=0.3)
    for c in (0, 1):
        axes[-1, c].set_xlabel("t (s)")
    axes[0, 0].set_title(f"formation error z_i = x_hat_i - h_i, t in [0, {max(r.horizon for r in runs):g}] s")
    axes[0, 1].set_title(f"zoom: t in [{lo:g}, {hi:g}] s")
    _legends(axes[0, 1], runs, n, colours)
    fig.suptitle(_title(runs))
    return fig


def measurement_error(runs: Sequence[RunData]):
    """||e_i(t)|| of every agent: whole run and tail."""
    fig = _figure("measurement_error")
    n = max(r.n for r in runs)
    colours = _agent_colours(n)
    lo, hi = _tail(runs)
    ax = fig.subplots(1, 2, squeeze=False)[0]
    for k, r in enumerate(runs):
        m = (r.t >= lo - 1e-12) & (r.t <= hi + 1e-12)
        for i in range(r.n):
            ax[0].plot(r.t, r.e_norm[i], color=colours[i], ls=LINESTYLES[k], lw=0.8)
            ax[1].plot(r.t[m], r.e_norm[i, m], color=colours[i], ls=LINESTYLES[k], lw=0.8)
    ax[0].set_xlim(0, max(r.horizon for r in runs))
    ax[1].set_xlim(lo, hi)
    ax[0].set_title("measurement error ||e_i|| = ||p_i(t_k) - p_i(t)|| (recording grid)")
    ax[1].set_title(f"zoom: t in [{lo:g}, {hi:g}] s")
    for a in ax:
        a.set_xlabel("t (s)")
        a.set_ylabel(f"||e_i|| {UNIT}")
        a.grid(alpha=0.3)
    _legends(ax[1], runs, n, colours)
    fig.suptitle(_title(runs))
    return fig


def formation_spread(runs: Sequence[RunData]):
    """D(t) on a log scale, with 5 % of D(0) and the settling time of each run."""
    fig = _figure("formation_spread")
    ax = fig.subplots()
    for k, r in enumerate(runs):
        colour = f"C{k}"
        ax.semilogy(r.t, np.maximum(r.D, 1e-300), color=colour, ls=LINESTYLES[k], lw=1.2,
                    label=f"{r.label}: D(t)")
        D0 = r.settling.get("D0")
        if D0:
            ax.axhline(0.05 * D0, color=colour, ls=":", lw=0.8, label=f"{r.label}: 5% of D(0)")
        ts = r.settling.get("settling_5pct_D0")
        if ts is not None:
            ax.axvline(ts, color=colour, ls="-.", lw=0.8, label=f"{r.label}: settled at {ts:.3f} s")
    ax.set_xlabel("t (s)")
    ax.set_ylabel(f"D(t) = max_ij ||z_i - z_j|| {UNIT}")
    ax.set_xlim(0, max(r.horizon for r in runs))
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_title("formation spread; " + _title(runs))
    return fig


def triggers(runs: Sequence[RunData]):
    """Trigger instants per agent (one row per agent), coloured by condition; one panel per run."""
    from matplotlib.lines import Line2D

    fig = _figure("triggers")
    axes = fig.subplots(len(runs), 1, squeeze=False, sharex=True)[:, 0]
    seen: dict[str, str] = {}
    for ax, r in zip(axes, runs):
        extra = iter(f"C{k}" for k in range(4, 10))
        for i in range(1, r.n + 1):
            ts, cs = r.events.get(i, (np.array([]), np.array([], dtype=object)))
            for c in dict.fromkeys(cs.tolist()):
                colour = COND_COLOURS.get(c) or seen.get(c) or next(extra, "0.5")
                seen[c] = colour
                sel = cs == c
                ax.scatter(ts[sel], np.full(int(sel.sum()), i), marker="|", s=60 if c == "init" else 30,
                           color=colour, linewidths=0.6)
        counts = {c: int(sum(int((r.events[i][1] == c).sum()) for i in r.events)) for c in r.conditions}
        ax.set_ylabel("agent")
        ax.set_ylim(0.4, r.n + 0.6)
        ax.set_yticks(range(1, r.n + 1) if r.n <= 16 else range(1, r.n + 1, max(1, r.n // 8)))
        ax.set_title(f"{r.label}: trigger instants ("
                     + ", ".join(f"({c}): {k}" for c, k in counts.items()) + ")", fontsize=10)
        ax.grid(alpha=0.3, axis="x")
        ax.set_xlim(0, max(q.horizon for q in runs))
    axes[-1].set_xlabel("t (s)")
    declared = ["init"] + [c for r in runs for c in r.conditions]
    order = sorted(seen, key=lambda c: declared.index(c) if c in declared else len(declared))
    handles = [Line2D([], [], color=seen[c], marker="|", ls="", markersize=10,
                      label="initial sample" if c == "init" else f"condition ({c})")
               for c in order]
    # outside the axes, on the right: inside, it hides the top rows at the end of the run
    fig.legend(handles=handles, fontsize=8, loc="outside right upper")
    return fig


def messages(runs: Sequence[RunData]):
    """Cumulative messages sent per agent (left) and in total (right)."""
    fig = _figure("messages")
    n = max(r.n for r in runs)
    colours = _agent_colours(n)
    ax = fig.subplots(1, 2, squeeze=False)[0]
    for k, r in enumerate(runs):
        allt = []
        for i in range(1, r.n + 1):
            ts = np.sort(r.sent.get(i, np.array([])))
            allt.append(ts)
            if ts.size:
                ax[0].step(np.r_[0.0, ts], np.arange(ts.size + 1), where="post", color=colours[i - 1],
                           ls=LINESTYLES[k], lw=0.9)
        tot = np.sort(np.concatenate(allt)) if allt else np.array([])
        ax[1].step(np.r_[0.0, tot], np.arange(tot.size + 1), where="post", color=f"C{k}",
                   ls=LINESTYLES[k], lw=1.2, label=f"{r.label}: {tot.size} messages")
    ax[0].set_title("cumulative messages sent, per agent")
    ax[1].set_title("cumulative messages sent, all agents")
    for a in ax:
        a.set_xlabel("t (s)")
        a.set_ylabel("messages sent (count)")
        a.set_xlim(0, max(r.horizon for r in runs))
        a.grid(alpha=0.3)
    _legends(ax[0], runs, n, colours)
    ax[1].legend(fontsize=8, loc="upper left")
    fig.suptitle(_title(runs))
    return fig


def network(runs: Sequence[RunData]):
    """Under a network: the age of the neighbour values used at each event (top) and the
    messages lost per 10 ms of virtual time (bottom), per agent."""
    fig = _figure("network")
    n = max(r.n for r in runs)
    colours = _agent_colours(n)
    ax = fig.subplots(2, 1, squeeze=False, sharex=True)[:, 0]
    h = max(r.horizon for r in runs)
    bins = np.arange(0.0, h + 0.01, 0.01)
    for k, r in enumerate(runs):
        log = r.log
        if log is None:
            continue
        ages, msg = log.ages, log.messages
        for i in range(1, r.n + 1):
            sel = (ages["agent"] == i) & (ages["age_ns"] >= 0)
            if sel.any():
                ax[0].plot(ages["t_ns"][sel] / NS, ages["age_ns"][sel] / 1e6, ls="none",
                           marker="o" if k == 0 else "x", ms=2, color=colours[i - 1], alpha=0.6)
            lost = msg["t_ns"][(msg["sender"] == i) & (msg["fate"] != "") &
                               (msg["fate"] != "delivered")] / NS
            if lost.size:
                cnt, _ = np.histogram(lost, bins)
                ax[1].step(bins[:-1], cnt, where="post", color=colours[i - 1], ls=LINESTYLES[k],
                           lw=0.7, alpha=0.5)
        lost_all = msg["t_ns"][(msg["fate"] != "") & (msg["fate"] != "delivered")] / NS
        if lost_all.size:
            cnt, _ = np.histogram(lost_all, bins)
            ax[1].step(bins[:-1], cnt, where="post", color="black", ls=LINESTYLES[k], lw=1.6,
                       label=f"{r.label}: all agents, {lost_all.size} lost of {len(msg)}")
        never = int((ages["age_ns"] < 0).sum())
        if never:
            ax[0].text(0.99, 0.97 - 0.06 * k, f"{r.label}: {never} uses of a neighbour never "
                       "heard from", ha="right", va="top", transform=ax[0].transAxes, fontsize=7)
    ax[0].set_ylabel("age of information at use (ms)")
    ax[0].set_title("age of each neighbour value used at an event")
    ax[1].set_ylabel("messages lost per 10 ms (sent by the agent)")
    ax[1].set_xlabel("t (s)")
    for a in ax:
        a.set_xlim(0, h)
        a.grid(alpha=0.3)
    _legends(ax[1], runs, n, colours)
    if any(r.log is not None and len(r.log.messages) for r in runs):
        from matplotlib.lines import Line2D

        ax[1].legend(handles=[Line2D([], [], color="black", ls=LINESTYLES[k], lw=1.6,
                                     label=f"{r.label}: all agents") for k, r in enumerate(runs)]
                     + [Line2D([], [], color=colours[i], lw=0.9, label=f"agent {i + 1}")
                        for i in range(min(n, 10))], fontsize=7, loc="upper right", ncol=3)
    fig.suptitle(_title(runs))
    return fig


def inter_event(runs: Sequence[RunData]):
    """Histogram of inter-event times (log-spaced bins), by the condition that ended the gap."""
    fig = _figure("inter_event")
    ax = fig.subplots()
    gaps: list[tuple[int, str, np.ndarray]] = []
    for k, r in enumerate(runs):
        by: dict[str, list[np.ndarray]] = {}
        for i, (ts, cs) in r.events.items():
            if ts.size > 1:
                g = np.diff(ts)
                for c in dict.fromkeys(cs[1:].tolist()):
                    by.setdefault(c, []).append(g[cs[1:] == c])
        for c, parts in by.items():
            gaps.append((k, c, np.concatenate(parts)))
    pos = np.concatenate([g[g > 0] for _, _, g in gaps]) if gaps else np.array([])
    if pos.size:
        bins = np.logspace(np.log10(pos.min()) - 0.05, np.log10(pos.max()) + 0.05, 50)
        for k, c, g in gaps:
            g = g[g > 0]
            if g.size:
                ax.hist(g, bins=bins, histtype="step", lw=1.3, ls=LINESTYLES[k],
                        color=COND_COLOURS.get(c, "0.4"),
                        label=f"{runs[k].label}: ended by ({c}), {g.size} gaps, min {g.min() * 1e3:.4g} ms")
        ax.set_xscale("log")
        ax.legend(fontsize=8)
    ax.set_xlabel("inter-event time t_{k+1} - t_k (s)")
    ax.set_ylabel("events (count)")
    ax.grid(alpha=0.3, which="both")
    ax.set_title("inter-event times, all agents; " + _title(runs))
    return fig


def formation_shape(runs: Sequence[RunData], instants: int = 4):
    """Per run (one row each): positions (x_i1, x_i2) about their centroid at a few instants,
    the reference h_i about its centroid dashed; last panel: paths of x_i - h_i in the plane."""
    fig = _figure("formation_shape")
    n = max(r.n for r in runs)
    colours = _agent_colours(n)
    axes = fig.subplots(len(runs), instants + 1, squeeze=False)
    for row, r in zip(axes, runs):
        h = r.x_hat - r.z
        idx = np.unique(np.linspace(0, r.t.size - 1, instants).round().astype(int))
        for a, j in zip(row, idx):
            P = r.x[:, j, :2] - r.x[:, j, :2].mean(axis=0)
            H = h[:, j, :2] - h[:, j, :2].mean(axis=0)
            ring = np.r_[np.arange(r.n), 0]
            a.plot(H[ring, 0], H[ring, 1], color="0.5", ls="--", lw=0.9)
            a.plot(P[ring, 0], P[ring, 1], color="0.2", lw=0.7)
            a.scatter(P[:, 0], P[:, 1], c=colours[:r.n], s=25, zorder=3)
            a.set_aspect("equal", adjustable="datalim")
            a.set_title(f"{r.label}: t = {r.t[j]:.3f} s", fontsize=9)
            a.set_xlabel(f"x_i1 - mean {UNIT}", fontsize=8)
            a.set_ylabel(f"x_i2 - mean {UNIT}", fontsize=8)
            a.grid(alpha=0.3)
        a = row[-1]
        d = r.x - h
        for i in range(r.n):
            a.plot(d[i, :, 0], d[i, :, 1], color=colours[i], lw=0.8)
            a.scatter(d[i, 0, 0], d[i, 0, 1], color=colours[i], marker="o", s=15)
        a.set_title(f"{r.label}: x_i - h_i over [0, {r.t[-1]:g}] s (o: start)", fontsize=9)
        a.set_xlabel(f"(x_i - h_i)_1 {UNIT}", fontsize=8)
        a.set_ylabel(f"(x_i - h_i)_2 {UNIT}", fontsize=8)
        a.grid(alpha=0.3)
    fig.suptitle("formation shape (solid: agents, dashed: reference h_i, both about their centroid); "
                 + _title(runs, styles=False), fontsize=10)
    return fig


MAKERS = {
    "formation_error": formation_error,
    "measurement_error": measurement_error,
    "formation_spread": formation_spread,
    "triggers": triggers,
    "messages": messages,
    "inter_event": inter_event,
    "formation_shape": formation_shape,
    "network": network,
}
#: Figures made only for a run under a network.
NETWORK_ONLY = ("network",)


def plot(paths: Sequence[str | Path], out_dir: str | Path, *, only: Sequence[str] | None = None,
         labels: Sequence[str] | None = None, prefix: str = "") -> list[Path]:
    """Write the figures of one log, or of two logs overlaid, as PNGs ``<prefix><figure>.png``
    in ``out_dir``; returns their paths."""
    from .errors import LogError

    if not 1 <= len(paths) <= 2:
        raise LogError(f"plot takes one or two logs; got {len(paths)}")
    names = list(only) if only else list(MAKERS)
    unknown = [x for x in names if x not in MAKERS]
    if unknown:
        raise LogError(f"unknown figure(s) {unknown}; expected some of {list(MAKERS)}")
    runs = [load(p, labels[k] if labels else None) for k, p in enumerate(paths)]
    if not only and not any(r.log is not None and r.log.scenario.get("network") for r in runs):
        names = [x for x in names if x not in NETWORK_ONLY]
    if len(runs) == 2 and runs[0].label == runs[1].label:
        runs[0].label, runs[1].label = runs[0].path.stem, runs[1].path.stem
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name in names:
        fig = MAKERS[name](runs)
        written.append(_save(fig, out, name, prefix))
    return written
