"""Figures checked through their matplotlib objects: the trigger raster's legend hides no trigger,
and with two logs the second run's D(t) is dashed, as the plot command says."""

from __future__ import annotations

import numpy as np
import pytest

from orchestrator import plot, simulation


@pytest.fixture(scope="module")
def st_run(paper, tmp_path_factory):
    """plot.RunData of a 0.05 s ST run of the paper scenario (its raster reaches the top right)."""
    sc, dz = paper
    sc = sc.with_overrides(horizon=0.05)
    path = tmp_path_factory.mktemp("plotfix") / "paper_st.mcap"
    simulation.run(sc, dz, "st", simulation.make_swarm("inprocess", sc.n_agents),
                   simulation.RunOptions(path=path, progress=False))
    return plot.load(path)


def _legends(fig) -> list:
    return list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]


@pytest.mark.parametrize("count", [1, 2])
def test_trigger_legend_covers_no_trigger(st_run, count):
    fig = plot.triggers([st_run] * count)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    legends = _legends(fig)
    assert legends, "the trigger raster has a legend"
    points = np.concatenate([c.get_offset_transform().transform(c.get_offsets())
                             for ax in fig.axes for c in ax.collections])
    assert len(points) == count * len(st_run.log.events)
    fig_box = fig.bbox
    for leg in legends:
        box = leg.get_window_extent(renderer)
        covered = ((points[:, 0] >= box.x0) & (points[:, 0] <= box.x1)
                   & (points[:, 1] >= box.y0) & (points[:, 1] <= box.y1))
        assert not covered.any(), f"the legend covers {int(covered.sum())} trigger marks"
        # and it is drawn whole, inside the figure
        assert fig_box.x0 <= box.x0 and box.x1 <= fig_box.x1
        assert fig_box.y0 <= box.y0 and box.y1 <= fig_box.y1


def test_formation_spread_second_run_dashed(st_run):
    a = plot.RunData(**{**st_run.__dict__, "label": "first"})
    b = plot.RunData(**{**st_run.__dict__, "label": "second"})
    ax = plot.formation_spread([a, b]).axes[0]
    d_lines = [ln for ln in ax.lines if ln.get_label().endswith(": D(t)")]
    assert [ln.get_label() for ln in d_lines] == ["first: D(t)", "second: D(t)"]
    assert [ln.get_linestyle() for ln in d_lines] == ["-", "--"]
    # the legend tells them apart the same way
    legend = {t.get_text(): h.get_linestyle() for t, h in
              zip(ax.get_legend().get_texts(), ax.get_legend().legend_handles)
              if t.get_text().endswith(": D(t)")}
    assert legend == {"first: D(t)": "-", "second: D(t)": "--"}


def test_load_takes_the_runlog_a_run_result_gives(st_run):
    """A `RunLog` read by orchestrator.log (as `RunResult.load()` returns) is used as it is."""
    from orchestrator.log import load_run

    rd = plot.load(load_run(st_run.path))
    assert rd.n == st_run.n and rd.label == st_run.label
    assert np.array_equal(rd.D, st_run.D) and np.array_equal(rd.t, st_run.t)
