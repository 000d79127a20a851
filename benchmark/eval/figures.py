"""Figures of a run: the relaxed-criteria curves (the paper's Figure 5 a and b), a grid of test samples
(Figure 6: image, force arrow, predicted and true motion) and the drawing of one ``predict`` query.

Drawing conventions (schematic, no camera model is used):

* force arrow: from the impact pixel along the force's azimuth phi drawn as image direction
  (cos phi, -sin phi), i.e. world +x to the right and +y (away from the camera) upwards, in the force's colour
  (:func:`force_colour`: the force image's colour wheel, hue = azimuth, saturation = the impulse; the one
  colour convention of every push drawing, ``benchmark.eval.show`` too); the query box in ``BOX_COLOUR``;
* motion: each step's unit direction (``benchmark.labels.directions.DIRECTIONS``) chained from the origin, seen
  in an oblique view (x right, z up, y receding up-right at 30 degrees); predicted solid ``PRED_COLOUR``, true
  dashed ``TRUE_COLOUR``; the step that stops is a red dot (as in the paper's Figure 6).
"""

from __future__ import annotations

import math
import textwrap
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmark.eval.metrics import EDIT_KS, KNEAR_KS
from benchmark.files.atomic import atomic_path
from benchmark.labels.directions import CLASS_NAMES, DIRECTIONS, STOP, describe

_OBLIQUE = (0.5 * math.cos(math.radians(30)), 0.5 * math.sin(math.radians(30)))  # receding-axis projection
TRUE_COLOUR = (40, 220, 40)  # RGB of true motion, every push drawing
PRED_COLOUR = (255, 140, 0)  # RGB of predicted motion
BOX_COLOUR = (255, 230, 0)  # RGB of the query object's box


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def force_colour(azimuth_deg: float, impulse: float) -> tuple[int, int, int]:
    """RGB (0-255) of a force arrow: the force image's colour wheel at its peak (hue = azimuth, saturation =
    the impulse |J| in N s on the force image's log scale)."""
    from benchmark.inputs.force_image import impulse_saturation, wheel_colour

    rgb = wheel_colour([azimuth_deg], [float(impulse_saturation(impulse))])[0]
    return tuple(int(round(255 * c)) for c in rgb)


def _unit(rgb) -> tuple[float, ...]:
    return tuple(c / 255.0 for c in rgb)


def motion_path(labels) -> np.ndarray:
    """(k + 1, 3) points: the origin, then each moving step's unit direction added, up to the first stop."""
    points = [np.zeros(3)]
    for label in np.asarray(labels).tolist():
        if label == STOP:
            break
        points.append(points[-1] + DIRECTIONS[label])
    return np.array(points)


def _project(points: np.ndarray) -> np.ndarray:
    cx, cy = _OBLIQUE
    return np.stack([points[:, 0] + cx * points[:, 1], points[:, 2] + cy * points[:, 1]], axis=1)


# ---------------------------------------------------------------------------------------- Figure 5 a / b


def relaxed_curves(curves: dict[str, dict], out_dir) -> tuple[Path, Path]:
    """Figure 5 a (k-nearest, k = 0..4) and b (edit distance <= k, k = 0..5) as two PNGs.

    ``curves``: label -> an evaluator metrics dict (``knear_k`` / ``edit_k`` keys). Returns the two paths.
    """
    plt = _plt()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, ks, key, xlabel, title in (
        ("fig5a_knear.png", KNEAR_KS, "knear_{}", "k (nearest directions counted as right)", "(a) k-nearest directions"),
        ("fig5b_edit.png", EDIT_KS, "edit_{}", "k (edit distance)", "(b) edit distance <= k"),
    ):
        fig, ax = plt.subplots(figsize=(4.6, 3.6), dpi=120)
        for label, metrics in curves.items():
            ax.plot(ks, [100.0 * metrics[key.format(k)] for k in ks], marker="o", label=label)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("test sequences correct (%)")
        ax.set_title(title)
        ax.set_xticks(list(ks))
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        path = out_dir / name
        _save(plt, fig, path)
        paths.append(path)
    return paths[0], paths[1]


def noise_curve_figure(curve: dict[float, float], out) -> Path:
    """The physics oracle's test exact accuracy (%) against the geometric noise of the boxes (centre sigma, cm)."""
    plt = _plt()
    noise = sorted(curve)
    fig, ax = plt.subplots(figsize=(4.6, 3.6), dpi=120)
    ax.plot([100.0 * n for n in noise], [100.0 * curve[n] for n in noise], marker="o")
    ax.set_xlabel("box centre noise sigma (cm)\n(yaw 1.5 deg and size 2.5 % per cm)")
    ax.set_ylabel("test exact (%)")
    ax.set_title("physics oracle, perturbed boxes")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return _save(plt, fig, Path(out))


# ------------------------------------------------------------------------------------- Figure 6 grid


@dataclass
class Sample:
    """One push to draw: its image (H, W, 3) uint8 at source resolution and the query."""

    rgb: np.ndarray
    box: tuple[float, float, float, float]  # x0, y0, x1, y1 source pixels
    point: tuple[float, float]  # impact pixel (u, v)
    azimuth_deg: float
    impulse: float  # |J|, N s
    predicted: np.ndarray  # (6,) labels
    truth: np.ndarray | None = None  # (6,) labels, if known
    title: str = ""


def _draw_image(ax, s: Sample) -> None:
    from matplotlib.patches import FancyArrow, Rectangle

    h, w = s.rgb.shape[:2]
    ax.imshow(s.rgb)
    x0, y0, x1, y1 = s.box
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, edgecolor=_unit(BOX_COLOUR), linewidth=1.2))
    from benchmark.inputs.force_image import impulse_saturation

    length = 0.15 * max(h, w) * (0.6 + 0.4 * float(impulse_saturation(s.impulse)))  # longer for a stronger push
    phi = math.radians(s.azimuth_deg)
    dx, dy = length * math.cos(phi), -length * math.sin(phi)
    ax.add_patch(FancyArrow(s.point[0] - dx, s.point[1] - dy, dx, dy, width=0.012 * max(h, w),
                            length_includes_head=True, facecolor=_unit(force_colour(s.azimuth_deg, s.impulse)),
                            edgecolor="black", linewidth=0.8))
    ax.plot([s.point[0]], [s.point[1]], "o", color="black", markersize=3)
    ax.set_xlim(0, w)
    ax.set_ylim(h, 0)
    ax.axis("off")


def _draw_motion(ax, predicted, truth=None) -> None:
    extent = 1.0
    for labels, style, colour, name in ((truth, "--", _unit(TRUE_COLOUR), "true"), (predicted, "-", _unit(PRED_COLOUR), "pred")):
        if labels is None:
            continue
        xy = _project(motion_path(labels))
        ax.plot(xy[:, 0], xy[:, 1], style, color=colour, marker=".", linewidth=2, label=name)
        ax.plot(xy[-1:, 0], xy[-1:, 1], "o", color="red", markersize=5)
        extent = max(extent, float(np.abs(xy).max()))
    for axis, colour in (((1, 0, 0), "0.6"), ((0, 1, 0), "0.6"), ((0, 0, 1), "0.6")):  # world axes
        xy = _project(np.array([[0, 0, 0], axis], dtype=float) * 0.6)
        ax.plot(xy[:, 0], xy[:, 1], color=colour, linewidth=0.8)
    ax.set_aspect("equal")
    lim = extent + 0.5
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_xticks([])
    ax.set_yticks([])
    ax.legend(fontsize=6, loc="lower left")


def _names(labels) -> str:
    return ", ".join(describe(labels))


def _caption(name: str, labels, width: int = 40) -> str:
    """``name: a, b, ...`` wrapped to ``width`` characters (a six-step sequence runs past its panel otherwise),
    continuation lines indented under the first name (the caption is left-aligned)."""
    return textwrap.fill(f"{name}: {_names(labels)}", width=width, subsequent_indent="      ",
                         break_on_hyphens=False)


def sample_grid(samples: list[Sample], out, columns: int = 3) -> Path:
    """Figure 6: per sample the image with box and force arrow beside its predicted / true motion."""
    return _save(_plt(), sample_figure(samples, columns), Path(out))


def sample_figure(samples: list[Sample], columns: int = 3):
    """The matplotlib figure of :func:`sample_grid` (laid out, not saved)."""
    plt = _plt()
    rows = max(1, math.ceil(len(samples) / columns))
    fig, axes = plt.subplots(rows, 2 * columns, figsize=(5.2 * columns, 3.4 * rows), dpi=100,
                             gridspec_kw={"width_ratios": [1.4, 1.0] * columns}, squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for i, s in enumerate(samples):
        r, c = divmod(i, columns)
        image_ax, motion_ax = axes[r, 2 * c], axes[r, 2 * c + 1]
        _draw_image(image_ax, s)
        motion_ax.axis("on")
        _draw_motion(motion_ax, s.predicted, s.truth)
        ok = s.truth is not None and np.array_equal(np.asarray(s.predicted), np.asarray(s.truth))
        text = _caption("pred", s.predicted)
        if s.truth is not None:
            text += "\n" + _caption("true", s.truth)
        image_ax.set_title(s.title, fontsize=7)
        motion_ax.set_title(text, fontsize=6, loc="left", color="darkgreen" if ok else ("darkred" if s.truth is not None else "black"))
    fig.tight_layout(h_pad=2.0)  # room between rows for a six-step caption (tests/test_figures.py)
    return fig


def _save(plt, fig, out: Path) -> Path:
    """Write a figure as PNG atomically (``benchmark.files.atomic``) and close it."""

    with atomic_path(out) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    return out


def draw_prediction(sample: Sample, out) -> Path:
    """The ``predict`` drawing: the query on the image and the predicted motion beside it."""
    plt = _plt()
    fig, (image_ax, motion_ax) = plt.subplots(1, 2, figsize=(9, 4), dpi=110, gridspec_kw={"width_ratios": [1.5, 1]})
    _draw_image(image_ax, sample)
    _draw_motion(motion_ax, sample.predicted, sample.truth)
    image_ax.set_title(sample.title or "query", fontsize=9)
    motion_ax.set_title("predicted: " + _names(sample.predicted), fontsize=8)
    fig.tight_layout()
    return _save(plt, fig, Path(out))


def pick_samples(truth: np.ndarray, predicted: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Rows to show: moving truths, about half predicted exactly and half not, in a seeded random order."""
    moving = truth[:, 0] != STOP
    exact = (truth == predicted).all(axis=1)
    right = np.flatnonzero(moving & exact)
    wrong = np.flatnonzero(moving & ~exact)
    rest = np.flatnonzero(~moving)
    k_right = min(len(right), n // 2)
    chosen = list(rng.permutation(right)[:k_right]) + list(rng.permutation(wrong)[: n - k_right])
    if len(chosen) < n:
        chosen += list(rng.permutation(rest)[: n - len(chosen)])
    return np.array(sorted(int(i) for i in chosen), dtype=np.int64)


__all__ = ["BOX_COLOUR", "CLASS_NAMES", "PRED_COLOUR", "TRUE_COLOUR", "Sample", "draw_prediction", "force_colour",
           "motion_path", "pick_samples", "relaxed_curves", "sample_figure", "sample_grid"]
