"""Pictures of pushes, like the paper's Figure 1. :func:`draw_push` (the run's sample grids): the image, the
object's box, the force arrow at the impact pixel, the motion drawn as chained arrows. :func:`figure1`
(``forscene-bench data show``): the simulated trajectory projected into the image, the impact point, the force
in magenta, the object zoomed with the force image over it, and a caption. Colours follow the push drawings'
convention (``benchmark.eval.figures``: true motion green, predicted orange, box yellow)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from benchmark.data.format import load_pushes
from benchmark.errors import UserError
from benchmark.eval.figures import BOX_COLOUR, PRED_COLOUR, TRUE_COLOUR, force_colour
from benchmark.files.images import read_rgb, write_png
from benchmark.labels.directions import DIRECTIONS, STOP, describe
from benchmark.scenes.model import load_scene

STEP_METRES = 0.15  # length in the world of one drawn motion step
FORCE_ARROW_METRES = 0.35  # length in the world of the drawn force arrow


def _bgr(rgb):
    return tuple(int(c) for c in rgb[::-1])


def motion_points(camera, start: np.ndarray, labels) -> np.ndarray:
    """Pixels (n + 1, 2) of a motion drawn from world point ``start``, one STEP_METRES segment per moving label."""
    points = [np.asarray(start, float)]
    for label in labels:
        if label == STOP:
            break
        points.append(points[-1] + STEP_METRES * DIRECTIONS[label])
    uv, _ = camera.project(np.stack(points))
    return uv


def draw_motion(canvas: np.ndarray, uv: np.ndarray, colour, thickness: int = 2) -> None:
    import cv2

    if len(uv) == 1:  # no motion: a ring where the object stays
        cv2.circle(canvas, tuple(int(x) for x in uv[0]), 7, _bgr(colour), thickness, cv2.LINE_AA)
    for a, b in zip(uv[:-1], uv[1:]):
        cv2.arrowedLine(canvas, tuple(int(x) for x in a), tuple(int(x) for x in b), _bgr(colour), thickness,
                        cv2.LINE_AA, tipLength=0.3)


def draw_push(rgb: np.ndarray, camera, row, true_labels, pred_labels=None, object_centre=None) -> np.ndarray:
    """The image (H, W, 3 uint8 RGB) with box, force arrow and motion drawn; returns a new RGB image."""
    import cv2

    canvas = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)
    x0, y0, x1, y1 = (int(round(row[k])) for k in ("box_x0", "box_y0", "box_x1", "box_y1"))
    cv2.rectangle(canvas, (x0, y0), (x1, y1), _bgr(BOX_COLOUR), 2, cv2.LINE_AA)
    colour = force_colour(row["azimuth_deg"], float(np.hypot(row["force_x"], row["force_y"])))
    point = np.array([row["impact_x"], row["impact_y"], row["impact_z"]])
    force = np.array([row["force_x"], row["force_y"], row["force_z"]])
    tip = point + FORCE_ARROW_METRES * force / max(np.linalg.norm(force), 1e-9)
    uv, _ = camera.project(np.stack([point - (tip - point), point]))  # the arrow ends at the impact point
    cv2.arrowedLine(canvas, tuple(int(x) for x in uv[0]), tuple(int(x) for x in uv[1]), (0, 0, 0), 6, cv2.LINE_AA, tipLength=0.25)
    cv2.arrowedLine(canvas, tuple(int(x) for x in uv[0]), tuple(int(x) for x in uv[1]), _bgr(colour), 3, cv2.LINE_AA, tipLength=0.25)
    centre = point if object_centre is None else object_centre
    draw_motion(canvas, motion_points(camera, centre, true_labels), TRUE_COLOUR, 3)
    text = "true: " + " ".join(describe(true_labels))
    cv2.putText(canvas, text, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 4, cv2.LINE_AA)
    cv2.putText(canvas, text, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, _bgr(TRUE_COLOUR), 2, cv2.LINE_AA)
    if pred_labels is not None:
        draw_motion(canvas, motion_points(camera, centre, pred_labels), PRED_COLOUR, 2)
        text = "pred: " + " ".join(describe(pred_labels))
        cv2.putText(canvas, text, (8, 46), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 4, cv2.LINE_AA)
        cv2.putText(canvas, text, (8, 46), cv2.FONT_HERSHEY_SIMPLEX, 0.6, _bgr(PRED_COLOUR), 2, cv2.LINE_AA)
    return cv2.cvtColor(canvas, cv2.COLOR_BGR2RGB)


def force_image_of(row) -> np.ndarray:
    """The push's force image at source resolution as (H, W, 3) uint8 RGB."""
    from benchmark.inputs.force_image import force_images, impulse_saturation

    h, w = int(row["image_height"]), int(row["image_width"])
    img = force_images(row["impact_u"], row["impact_v"], row["azimuth_deg"],
                       impulse_saturation(np.hypot(row["force_x"], row["force_y"])), (h, w))[0]
    return (np.transpose(img, (1, 2, 0)) * 255).round().astype(np.uint8)


FORCE_COLOUR = (255, 0, 220)  # RGB of the force arrow in `data show`: magenta, a colour no motion or box uses
CAPTION_PX = 58  # height of the caption strip under the picture


def trajectory_key(push_id: str, field: str) -> str:
    """The key of a push's array in its scene's ``trajectories.npz`` (``docs/dataset.md``)."""
    return f"{push_id.replace('/', ':')}:{field}"


def _outlined_text(canvas, text: str, org, scale: float, colour_bgr, thickness: int = 1) -> None:
    import cv2

    cv2.putText(canvas, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, colour_bgr, thickness, cv2.LINE_AA)


def figure1(rgb: np.ndarray, camera, row, trajectory: np.ndarray | None, force_rgb: np.ndarray) -> np.ndarray:
    """The paper's Figure 1 for one push: the image with the object's box, the impact point, the force arrow
    (``FORCE_COLOUR``) and the simulated trajectory of the object's centre projected into it (``TRUE_COLOUR``,
    a dot per sample, a ring where it ends); beside it the object zoomed with the force image laid over it; under
    both a caption (push, category, impulse, label) that never covers the drawing. (H + CAPTION_PX, W + H, 3) RGB."""
    import cv2

    h, w = rgb.shape[:2]
    canvas = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)
    x0, y0, x1, y1 = (int(round(row[k])) for k in ("box_x0", "box_y0", "box_x1", "box_y1"))
    cv2.rectangle(canvas, (x0, y0), (x1, y1), _bgr(BOX_COLOUR), 2, cv2.LINE_AA)
    if trajectory is not None and len(trajectory):
        uv, _ = camera.project(np.asarray(trajectory, float))
        pts = np.round(uv).astype(np.int32)
        cv2.polylines(canvas, [pts.reshape(-1, 1, 2)], False, (0, 0, 0), 5, cv2.LINE_AA)
        cv2.polylines(canvas, [pts.reshape(-1, 1, 2)], False, _bgr(TRUE_COLOUR), 2, cv2.LINE_AA)
        for p in pts:
            cv2.circle(canvas, tuple(int(v) for v in p), 3, _bgr(TRUE_COLOUR), -1, cv2.LINE_AA)
        cv2.circle(canvas, tuple(int(v) for v in pts[-1]), 8, _bgr(TRUE_COLOUR), 2, cv2.LINE_AA)
    point = np.array([row["impact_x"], row["impact_y"], row["impact_z"]])
    force = np.array([row["force_x"], row["force_y"], row["force_z"]])
    tail = point - FORCE_ARROW_METRES * force / max(np.linalg.norm(force), 1e-9)
    uv, _ = camera.project(np.stack([tail, point]))  # the arrow ends at the impact point
    a, b = (tuple(int(round(v)) for v in q) for q in uv)
    cv2.arrowedLine(canvas, a, b, (0, 0, 0), 6, cv2.LINE_AA, tipLength=0.25)
    cv2.arrowedLine(canvas, a, b, _bgr(FORCE_COLOUR), 3, cv2.LINE_AA, tipLength=0.25)
    impact = (int(round(float(row["impact_u"]) + 0.5)), int(round(float(row["impact_v"]) + 0.5)))
    cv2.circle(canvas, impact, 5, (0, 0, 0), -1, cv2.LINE_AA)
    cv2.circle(canvas, impact, 3, (255, 255, 255), -1, cv2.LINE_AA)

    # the object zoomed (a square around its box, at least 64 px), the force image laid over it at half strength
    side = max(64, int(1.8 * max(x1 - x0, y1 - y0)))
    cx, cy = (x0 + x1) // 2, (y0 + y1) // 2
    left, top = min(max(0, cx - side // 2), max(0, w - side)), min(max(0, cy - side // 2), max(0, h - side))
    crop = np.ascontiguousarray(canvas[top:top + side, left:left + side])  # the drawing too, magnified
    force_crop = cv2.cvtColor(np.ascontiguousarray(force_rgb[top:top + side, left:left + side]), cv2.COLOR_RGB2BGR)
    zoom = cv2.addWeighted(crop, 0.75, force_crop, 0.6, 0)
    zoom = cv2.resize(zoom, (h, h), interpolation=cv2.INTER_LINEAR)
    _outlined_text(zoom, "object zoomed, force image over it", (8, 20), 0.5, (255, 255, 255), 1)

    picture = np.concatenate([canvas, np.full((h, 8, 3), 255, np.uint8), zoom[:, : h - 8]], axis=1)
    caption = np.full((CAPTION_PX, picture.shape[1], 3), 255, np.uint8)
    impulse = float(np.hypot(row["force_x"], row["force_y"]))
    _outlined_text(caption, f"{row['push_id']}   {row['category']}   |J| = {impulse:.2f} N s   "
                   f"(magenta: the force; yellow: the object; green: where it went)", (8, 22), 0.5, (0, 0, 0))
    labels = [int(row[f"label_{t}"]) for t in range(6)]
    _outlined_text(caption, "label: " + " ".join(describe(labels)), (8, 46), 0.55, _bgr((0, 130, 0)), 1)
    return cv2.cvtColor(np.concatenate([picture, caption], axis=0), cv2.COLOR_BGR2RGB)


def show_sample(dataset_dir, sample: str, out) -> Path:
    """Write the paper's Figure 1 for one push (by push_id or row number) to ``out`` (:func:`figure1`)."""

    dataset_dir = Path(dataset_dir)
    table = load_pushes(dataset_dir)
    if sample in set(table["push_id"]):
        row = table[table["push_id"] == sample].iloc[0]
    elif sample.isdigit() and int(sample) < len(table):
        row = table.iloc[int(sample)]
    else:
        raise UserError(f"--sample {sample!r}: not a push_id nor a row number below {len(table)} in {dataset_dir}")
    scene_dir = dataset_dir / "scenes" / row["scene_id"]
    scene = load_scene(scene_dir / "scene.json")
    rgb = read_rgb(dataset_dir / row["rgb_path"], error=UserError)
    trajectory = None
    if (scene_dir / "trajectories.npz").is_file():
        with np.load(scene_dir / "trajectories.npz") as z:
            key = trajectory_key(row["push_id"], "position")
            trajectory = z[key] if key in z.files else None
    return write_png(out, figure1(rgb, scene.camera, row, trajectory, force_image_of(row)))
