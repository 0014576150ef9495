"""The result figures render to valid PDFs from full, partial and empty frames."""

import numpy as np
import pandas as pd
import pytest
from matplotlib.colors import to_rgb
from matplotlib.patches import Rectangle

from m3l.figures import results as fr

TASKS = ("insertion", "door", "hand")
METHODS = fr.METHOD_ORDER


def summary(tasks=TASKS, methods=METHODS):
    rows = [{"task": t, "method": m, "condition": c, "n_seeds": 5,
             "success_mean": 0.2 + 0.1 * i, "success_se": 0.05 if i else np.nan,
             "return_mean": float(i), "return_se": 0.1}
            for t in tasks for i, m in enumerate(methods) for c in ("train", "test")]
    return pd.DataFrame(rows)


def curves(tasks=TASKS, methods=METHODS, frame_stacks=(None,)):
    steps = np.linspace(0, 3e6, 11)
    rows = [dict(task=t, method=m, metric=metric, env_steps=s, mean=s / 3e6 * (i + 1) / 5,
                 se=0.05, n_seeds=5, **({} if k is None else {"frame_stack": k}))
            for t in tasks for i, m in enumerate(methods) for k in frame_stacks
            for metric in ("success_rate", "ep_return_mean") for s in steps]
    return pd.DataFrame(rows)


def assert_pdf(fig, path):
    out = fr.save_pdf(fig, path)
    assert out == path and path.read_bytes()[:4] == b"%PDF"
    assert [p.name for p in path.parent.iterdir()] == [path.name]  # no temp file left


def bars(ax):
    return [p for p in ax.patches if isinstance(p, Rectangle) and p.get_height() > 0]


def test_generalization_figure(tmp_path):
    fig = fr.plot_generalization(summary())
    assert len(fig.axes) == 3
    assert [ax.get_title() for ax in fig.axes] == [
        "Tactile Insertion", "Door Opening", "In-hand Rotation"]
    labels = [t.get_text() for t in fig.axes[0].get_xticklabels()]
    assert labels == ["M3L", "M3L (vision policy)", "Sequential", "Vision only", "End-to-end"]
    heights = [b.get_height() for b in bars(fig.axes[0])]
    assert heights == pytest.approx([0.2, 0.3, 0.4, 0.5, 0.6])
    assert_pdf(fig, tmp_path / "fig5" / "generalization.pdf")


def test_generalization_with_missing_tasks_and_methods(tmp_path):
    fig = fr.plot_generalization(summary(tasks=("door",), methods=("vision_only", "m3l")))
    assert len(fig.axes) == 1
    labels = [t.get_text() for t in fig.axes[0].get_xticklabels()]
    assert labels == ["M3L", "Vision only"]  # paper order, whatever order the frame had
    assert_pdf(fig, tmp_path / "partial.pdf")


def test_empty_frames_still_render(tmp_path):
    assert_pdf(fr.plot_generalization(summary().iloc[0:0]), tmp_path / "a" / "g.pdf")
    assert_pdf(fr.plot_baselines(curves().iloc[0:0]), tmp_path / "b" / "b.pdf")
    assert_pdf(fr.plot_frame_stack(curves(frame_stacks=(4,)).iloc[0:0]),
               tmp_path / "c" / "f.pdf")


def test_one_colour_per_method_across_figures():
    methods = ("m3l", "end_to_end")
    gen = fr.plot_generalization(summary(methods=methods))
    base = fr.plot_baselines(curves(methods=methods))
    bar_colours = [to_rgb(b.get_facecolor()) for b in bars(gen.axes[0])]
    line_colours = [to_rgb(line.get_color()) for line in base.axes[0].get_lines()]
    # flat lists of channels: pytest.approx rejects nested sequences (pytest >= 9)
    expected = [c for m in methods for c in to_rgb(fr.METHOD_PALETTE[m])]
    assert [c for rgb in bar_colours for c in rgb] == pytest.approx(expected)
    assert [c for rgb in line_colours for c in rgb] == pytest.approx(expected)


def test_baselines_figure(tmp_path):
    fig = fr.plot_baselines(curves(tasks=("insertion", "hand")))
    assert len(fig.axes) == 2
    assert len(fig.axes[0].get_lines()) == len(METHODS)
    assert len(fig.axes[0].collections) == len(METHODS)  # one s.e. band per method
    assert_pdf(fig, tmp_path / "baselines.pdf")


def test_baselines_use_four_frames_when_a_sweep_is_mixed_in():
    fig = fr.plot_baselines(curves(methods=("m3l",), frame_stacks=(1, 4)))
    line = fig.axes[0].get_lines()[0]
    assert line.get_ydata()[-1] == pytest.approx(0.2)  # one line, not an average of k's


def test_frame_stack_figure(tmp_path):
    data = curves(tasks=("insertion",), methods=("m3l",), frame_stacks=(1, 2, 4))
    fig = fr.plot_frame_stack(data)
    ax = fig.axes[0]
    assert len(ax.get_lines()) == 3
    assert [t.get_text() for t in ax.get_legend().get_texts()] == [
        "1 frame", "2 frames", "4 frames"]
    assert_pdf(fig, tmp_path / "frame_stack.pdf")


def test_missing_columns_are_named():
    with pytest.raises(ValueError, match="'success_se'"):
        fr.plot_generalization(summary().drop(columns=["success_se"]))
    with pytest.raises(ValueError, match="'frame_stack'"):
        fr.plot_frame_stack(curves())
    with pytest.raises(ValueError, match="'env_steps'"):
        fr.plot_baselines(curves().drop(columns=["env_steps"]))


def test_pdf_bytes_are_reproducible(tmp_path):
    fr.save_pdf(fr.plot_generalization(summary()), tmp_path / "a.pdf")
    fr.save_pdf(fr.plot_generalization(summary()), tmp_path / "b.pdf")
    assert (tmp_path / "a.pdf").read_bytes() == (tmp_path / "b.pdf").read_bytes()


def test_learning_curves_show_success_and_return_per_task(tmp_path):
    fig = fr.plot_learning_curves(curves(tasks=("insertion", "door")))
    assert len(fig.axes) == 4  # 2 metrics x 2 tasks
    assert [ax.get_title() for ax in fig.axes[:2]] == ["Tactile Insertion", "Door Opening"]
    assert fig.axes[0].get_ylabel() == fr.METRIC_LABELS["success_rate"]
    assert fig.axes[2].get_ylabel() == fr.METRIC_LABELS["ep_return_mean"]
    assert len(fig.axes[0].get_lines()) == len(METHODS)  # one mean line per method
    top = max(line.get_ydata().max() for line in fig.axes[0].get_lines())
    assert top == pytest.approx(1.0)  # the last method's curve ends at (4 + 1) / 5
    assert_pdf(fig, tmp_path / "curves.pdf")
    png = fr.save_png(fig, tmp_path / "curves.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_learning_curves_of_a_variant_sweep_get_one_line_each():
    data = curves(tasks=("insertion",), methods=("m3l",))
    data = pd.concat([data.assign(variant="easy"), data.assign(variant="paper")])
    fig = fr.plot_learning_curves(data)
    assert len(fig.axes[0].get_lines()) == 2
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert legend == ["m3l / easy", "m3l / paper"]


def test_variants_that_share_a_method_get_a_bar_and_a_line_each():
    """A ladder: one method, variants differing in env settings; each is its own bar and line."""
    bars_data = summary(tasks=("insertion",), methods=("m3l",))
    bars_data = pd.concat([bars_data.assign(variant="easy"),
                           bars_data.assign(variant="paper", success_mean=0.6)])
    (ax,) = fr.plot_generalization(bars_data).axes
    assert [t.get_text() for t in ax.get_xticklabels()] == ["m3l / easy", "m3l / paper"]
    assert texts(ax) == ["0.20", "0.60"]
    data = curves(tasks=("insertion",), methods=("m3l",))
    data = pd.concat([data.assign(variant="easy"), data.assign(variant="paper", mean=data["mean"] / 2)])
    fig = fr.plot_baselines(data)
    (ax,) = fig.axes
    assert [line.get_ydata().max() for line in ax.get_lines()] == pytest.approx([0.2, 0.1])
    assert [t.get_text() for t in fig.legends[0].get_texts()] == ["m3l / easy", "m3l / paper"]
    legend = fr.plot_frame_stack(data.assign(frame_stack=4)).axes[0].get_legend()
    assert [t.get_text() for t in legend.get_texts()] == ["4 frames / easy", "4 frames / paper"]
    # the frame-stack ablation's variants are its k values: one line per k, named by k
    ablation = pd.concat([data[data["variant"] == "easy"].assign(variant="k1", frame_stack=1),
                          data[data["variant"] == "easy"].assign(variant="k4", frame_stack=4)])
    fs = fr.plot_frame_stack(ablation)
    assert [t.get_text() for t in fs.axes[0].get_legend().get_texts()] == ["1 frame", "4 frames"]
    fig = fr.plot_baselines(ablation)  # the main setting (k = 4) only, named by method
    assert len(fig.axes[0].get_lines()) == 1
    assert [t.get_text() for t in fig.legends[0].get_texts()] == ["M3L"]


def texts(ax):
    return [t.get_text() for t in ax.texts]


def test_a_success_axis_spans_zero_to_one_even_when_nothing_was_learned():
    flat = curves(tasks=("insertion", "door"), frame_stacks=(1, 4)).assign(mean=0.0, se=0.0)
    none = summary(tasks=("insertion",)).assign(success_mean=0.0, success_se=0.0)
    # the success panels of each figure (learning_curves: its first row, one panel per task)
    figures = {"baselines": fr.plot_baselines(flat).axes, "frame_stack": fr.plot_frame_stack(flat).axes,
               "learning_curves": fr.plot_learning_curves(flat).axes[:2],
               "generalization": fr.plot_generalization(none).axes}
    for name, rate_axes in figures.items():
        for ax in rate_axes:
            low, high = ax.get_ylim()
            assert -0.05 <= low <= 0 and 1 <= high <= 1.15, (name, low, high)
            assert ax.get_yticks()[-1] == pytest.approx(1.0), name


def test_zero_bars_show_their_value_and_missing_ones_say_na():
    data = summary(tasks=("insertion", "door"), methods=("m3l", "vision_only"))
    data.loc[(data["method"] == "m3l") & (data["task"] == "insertion"), "success_mean"] = 0.0
    data = data[~((data["method"] == "vision_only") & (data["task"] == "door"))]
    fig = fr.plot_generalization(data)
    insertion, door = fig.axes
    assert texts(insertion) == ["0.00", "0.30"]  # a zero is labelled, not just a missing bar
    assert texts(door) == ["0.20", "n/a"]  # the method keeps its slot, marked n/a
    assert [t.get_text() for t in door.get_xticklabels()] == ["M3L", "Vision only"]
    assert [b.get_x() + b.get_width() / 2 for b in bars(door)] == pytest.approx([0.0])


def test_baselines_name_the_methods_a_panel_has_no_curve_for():
    data = curves(tasks=("insertion", "door"), methods=("m3l", "end_to_end"))
    data = data[~((data["task"] == "door") & (data["method"] == "end_to_end"))]
    insertion, door = fr.plot_baselines(data).axes
    assert texts(insertion) == [] and texts(door) == ["n/a: End-to-end"]
