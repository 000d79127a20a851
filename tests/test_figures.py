"""Figure 6 (``fig6_samples.png``): the captions of the longest sequences stay inside their own column and row
(they once ran into the neighbouring panel's title), and name every step, in order."""

from __future__ import annotations

import numpy as np

from benchmark.eval.figures import Sample, sample_figure

# the longest direction names, six steps: the widest caption a six-step sequence can have
LONGEST = np.array([13, 15, 9, 11, 13, 15])  # left-toward-down, right-toward-down, right-away-down, ...
NAMES = ["left-toward-down", "right-toward-down", "right-away-down", "left-away-down", "left-toward-down",
         "right-toward-down"]


def samples(n: int) -> list[Sample]:
    rgb = np.full((240, 320, 3), 128, np.uint8)
    return [Sample(rgb=rgb, box=(40, 50, 160, 200), point=(100, 120), azimuth_deg=30.0, impulse=2.0,
                   predicted=LONGEST, truth=LONGEST[::-1].copy(), title=f"scene-{i:04d} push 0 chair")
            for i in range(n)]


def test_a_six_step_caption_names_every_step_in_order():
    fig = sample_figure(samples(1), columns=1)
    text = fig.axes[1].get_title(loc="left")
    pred, true = text.split("\ntrue: ")
    assert " ".join(pred.removeprefix("pred: ").split()) == ", ".join(NAMES)
    assert " ".join(true.split()) == ", ".join(NAMES[::-1])
    assert max(len(line) for line in text.splitlines()) <= 40


def test_no_panel_with_its_title_overlaps_another():
    fig = sample_figure(samples(6), columns=3)
    renderer = fig.canvas.get_renderer()
    boxes = [ax.get_tightbbox(renderer) for ax in fig.axes]  # each panel with its title, display pixels
    width, height = fig.canvas.get_width_height()
    for i, box in enumerate(boxes):
        assert box.x0 >= 0 and box.y0 >= 0 and box.x1 <= width and box.y1 <= height, f"panel {i} leaves the figure"
        for j in range(i + 1, len(boxes)):
            assert not box.overlaps(boxes[j]), f"panel {i} and its title overlap panel {j}"
