"""Pictures of pushes, like the paper's Figure 1: the image, the object's box, the force arrow at the impact
pixel, the motion drawn as chained arrows, and the force image beside it. Colours are the push drawings' one
convention (``benchmark.eval.figures``: force arrow in the force image's colour, true motion green, predicted
orange, box yellow)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from benchmark.eval.figures import BOX_COLOUR, PRED_COLOUR, TRUE_COLOUR, force_colour
from benchmark.labels.directions import DIRECTIONS, STOP, describe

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


def show_sample(dataset_dir, sample: str, out) -> Path:
    """Write the Figure-1-style picture of one push (by push_id or row number) to ``out``."""
    from benchmark.errors import UserError
    from benchmark.files.images import read_rgb, write_png
    from benchmark.data.format import LABEL_COLUMNS, load_pushes
    from benchmark.scenes.model import load_scene

    dataset_dir = Path(dataset_dir)
    table = load_pushes(dataset_dir)
    if sample in set(table["push_id"]):
        row = table[table["push_id"] == sample].iloc[0]
    elif sample.isdigit() and int(sample) < len(table):
        row = table.iloc[int(sample)]
    else:
        raise UserError(f"--sample {sample!r}: not a push_id nor a row number below {len(table)} in {dataset_dir}")
    scene = load_scene(dataset_dir / "scenes" / row["scene_id"] / "scene.json")
    rgb = read_rgb(dataset_dir / row["rgb_path"], error=UserError)
    obj = scene.object(int(row["object_id"]))
    picture = draw_push(rgb, scene.camera, row, row[LABEL_COLUMNS].to_numpy(int), object_centre=obj.box.center)
    panel = np.concatenate([picture, np.full((picture.shape[0], 8, 3), 255, np.uint8), force_image_of(row)], axis=1)
    return write_png(out, panel)
