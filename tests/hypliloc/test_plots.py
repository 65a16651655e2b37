"""Map views: easting across, northing up, metres from a stated round origin; ``hypliloc show`` on a cache; the
learning curve readable for runs of 1 to 150 epochs."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
from matplotlib.figure import Figure

from hypliloc.cli import main
from hypliloc.data import preprocess as pp
from hypliloc.plots import learning_curve_figure, map_axes, trajectory_figure
from tests.hypliloc.writers import oxford_run


@pytest.fixture
def captured(monkeypatch):
    """The figures saved during the test."""
    figs = []
    real = Figure.savefig

    def save(self, *a, **kw):
        figs.append(self)
        return real(self, *a, **kw)

    monkeypatch.setattr(Figure, "savefig", save)
    return figs


def test_trajectory_map_has_easting_across_and_northing_up(tmp_path, captured):
    # a drive due east (x = northing constant, y = easting growing) in UTM-sized coordinates
    t_gt = np.stack([np.full(20, 5735123.0), 620000.0 + np.arange(20) * 10.0, np.zeros(20)], axis=1)
    t_pred = t_gt + 1.0
    trajectory_figure(t_gt, t_pred, np.ones(20), np.array(["r"] * 20), tmp_path / "t.png")
    ax = captured[0].axes[0]
    line = ax.lines[0]
    np.testing.assert_allclose(line.get_xdata(), np.arange(20) * 10.0)  # easting - 620000
    np.testing.assert_allclose(line.get_ydata(), np.full(20, 23.0))  # northing - 5735100
    assert ax.get_xlabel() == "easting - 620000 (m)" and ax.get_ylabel() == "northing - 5735100 (m)"
    assert "metres from easting 620000, northing 5735100" in captured[0]._suptitle.get_text()
    pts = ax.collections[0].get_offsets()  # predictions as dots (clusters stay visible), not a line
    np.testing.assert_allclose(pts[:, 0], np.arange(20) * 10.0 + 1.0)
    assert map_axes(True) == (0, 1, "x", "y")


def test_show_draws_a_cache(tmp_path, capsys):
    root = tmp_path / "city"
    rng = np.random.default_rng(0)
    for k, run in enumerate(("run-a", "run-b")):
        oxford_run(root / run, rng, n_scans=6, n_points=300, t0=1_000_000_000 + k * 10_000_000)
    (root / "splits.json").write_text(json.dumps({"train": ["run-a"], "val": ["run-b"], "test": ["run-b"]}))
    cache = pp.preprocess("sim", root, config=pp.PreprocessConfig(num_points=64, height=16, width=64), workers=1,
                          progress=False)
    capsys.readouterr()
    assert main(["show", "--data", str(cache), "--split", "test", "--index", "2"]) == 0
    assert (cache / "show.png").stat().st_size > 20_000
    assert main(["show", "--data", str(cache), "--index", "99"]) == 2
    assert "--index 99 is out of range: split 'train' has 6 scans" in capsys.readouterr().err
    assert main(["show", "--data", str(tmp_path)]) == 2


def test_learning_curve_draws_the_validated_epochs(tmp_path, captured):
    records = [{"epoch": e, "train": {"loss": 2.0 / e}} for e in range(1, 5)]
    for r in records[1::2]:
        r["val"] = {"t_mean": 50.0 / r["epoch"], "t_median": 40.0 / r["epoch"], "r_mean": 9.0, "r_median": 3.0}
    path = learning_curve_figure(records, tmp_path / "curve.png", title="run")
    assert path.stat().st_size > 10_000
    left, right, loss = captured[0].axes[:3]
    t_mean = left.get_lines()[0]
    assert list(t_mean.get_xdata()) == [2, 4] and list(t_mean.get_ydata()) == [25.0, 12.5]
    assert "validation translation error" in left.get_ylabel() and "training loss" in loss.get_ylabel()
    assert left.get_yscale() == "linear"  # within a factor of 10: linear; wider: log
    assert list(loss.get_lines()[0].get_ydata()) == [2.0, 1.0, 2.0 / 3, 0.5]
    with pytest.raises(ValueError, match="at least one"):
        learning_curve_figure([], tmp_path / "none.png")


def _log(n: int, every: int) -> list[dict]:
    """``n`` epochs of a run validated every ``every`` epochs (and the last), errors falling from 140 m / 12 deg."""
    records = []
    for e in range(1, n + 1):
        r = {"epoch": e, "train": {"loss": 3.0 * math.exp(-e / 20) - 0.5}}
        if e % every == 0 or e == n:
            r["val"] = {"t_mean": 140 * math.exp(-e / 15) + 0.8, "t_median": 40 * math.exp(-e / 15) + 0.5,
                        "r_mean": 12 * math.exp(-e / 40) + 1, "r_median": 8 * math.exp(-e / 40) + 0.7}
        records.append(r)
    return records


PLAIN = re.compile(r"^[-\u2212]?\d+(\.\d+)?$")  # 40, 0.5, -1.5 (matplotlib's minus sign too)


@pytest.mark.parametrize("n, every", [(1, 1), (2, 1), (60, 5), (150, 5)])
def test_learning_curve_is_readable_for_1_to_150_epochs(tmp_path, captured, n, every):
    learning_curve_figure(_log(n, every), tmp_path / "curve.png", title="run")
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = captured[0]
    FigureCanvasAgg(fig).draw()  # closed after saving: drawn again (the same layout) to measure it
    renderer = fig.canvas.get_renderer()
    panels = fig.axes
    figure_box = fig.bbox
    for ax in panels:
        lo, hi = ax.get_xlim()
        ticks = [t for t in ax.get_xticks() if lo <= t <= hi]
        assert 1 <= len(ticks) <= 10 and all(float(t).is_integer() for t in ticks), (n, ax.get_ylabel(), ticks)
        assert lo < 1 and hi > n  # every epoch inside the axes
        labels = [t.get_text() for t in [*ax.get_xticklabels(), *ax.get_yticklabels(),
                                         *ax.get_yticklabels(minor=True)] if t.get_text()]
        assert labels and all(PLAIN.match(t) for t in labels), (n, ax.get_ylabel(), labels)
        assert ax.get_yaxis().get_offset_text().get_text() == ""
        for line in ax.get_lines():  # a one-epoch series is a point: visible only with a marker
            assert line.get_marker() not in (None, "", " ", "None"), (n, line.get_label())
        legend = ax.get_legend()
        if legend is not None:
            box = legend.get_window_extent(renderer)
            assert not any(box.overlaps(other.get_window_extent(renderer)) for other in panels), (n, ax.get_ylabel())
            assert figure_box.contains(box.x0, box.y0) and figure_box.contains(box.x1, box.y1)
    assert sum(ax.get_legend() is not None for ax in panels) == 2  # translation and rotation
    if n >= 60:  # 140 m down to about 1 m: a log axis, ticked at 1-2-5 values
        assert panels[0].get_yscale() == "log"
        assert {"1", "10", "100"} <= {t.get_text() for t in panels[0].get_yticklabels()}
