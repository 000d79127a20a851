"""SUN RGB-D as a scene source: the paper's real images, their annotated boxes and room layout, rebuilt.

Reading (docs/conventions.md, "SUN RGB-D on disk", is binding):

* A *scene folder* is a folder with an ``image/`` folder, or with ``intrinsics.txt`` and an
  ``annotation3Dfinal/`` folder, anywhere under the root (all sensors; the deeper ``xtion/sun3ddata`` ones too).
  Folders whose name starts with '.' are never entered (an export's temporary folders).
* ``intrinsics.txt``: row-major 3x3 K. ``extrinsics/*.txt``: 3x4, the one named by the annotation's
  ``extrinsics`` key, else the last in sorted order; only its 3x3 rotation E is used (orthonormalised).
* ``image/*.jpg``: the image the models see, stored as is; its size (from its header) gives the camera size.
* ``depth/*.png``: 16-bit, rotated right by 3 bits, millimetres, 0 invalid, clamped at 8 m.
* ``annotation3Dfinal/index.json``: ``objects[i]`` is null (skipped, counted) or ``{name, polygon:[{X, Z, Ymin,
  Ymax}]}`` in a frame with the camera at the origin and Y down. Object ``i`` gets id ``i + 1``. An optional
  ``"static": true`` (not in SUN RGB-D; our export writes it for static fixtures) marks the object static.
* ``annotation3Dlayout/index.json``: the object named ``room``: floor polygon (X, Z), ``Ymax`` = floor,
  ``Ymin`` = ceiling. A wall stands on every polygon edge except the two touching *the vertex at the camera*
  (the vertex nearest the camera, if it is within ``camera_vertex_radius`` of it). No room: skipped, 'no layout'.
* Scene id: the folder's path under the root with '/' replaced by '__' (``kv1__b3dodata__img_0063``).
* A scene that cannot be used is skipped with a short reason (``missing intrinsics.txt``, ``depth PNG not
  16-bit``, ``invalid JSON``, ``no layout``, ...) and counted in the build report; a bad object entry (null,
  a polygon of fewer than 4 points, zero height, ...) is dropped and counted by reason. Annotation JSON that
  does not parse gets one lenient repair (see :func:`read_json_lenient`) before the scene is skipped.

The modules, by concern:

* ``files``: small readers (lenient JSON, matrices, image headers) and the depth PNG codec;
* ``frames``: SUN RGB-D frames to ours, a box from an annotation polygon, the layout's walls;
* ``support``: the support policy for floating and overlapping boxes (:func:`apply_support`);
* ``reader``: one scene folder -> a scene (:func:`read_scene`) and its images (:func:`load_images`);
* ``split``: the official ``allsplit.mat`` (:func:`read_split_file`);
* ``source``: every scene folder under a root as a scene source (:class:`SunRgbdSource`);
* ``export``: any scene written in the same folder layout (:func:`export_scene`).

Category names are normalised (:func:`benchmark.scenes.categories.normalise_name`); every name is kept as an
obstacle, the 50 of ``PUSHED_CATEGORIES`` are pushed, the static categories are immovable. A scene the split
file does not list (or every scene, without a split file) gets :func:`benchmark.scenes.splits.hash_split`.
"""

from benchmark.scenes.sunrgbd.export import EXPORT_EXTRINSICS, export_scene
from benchmark.scenes.sunrgbd.files import (DEPTH_CLAMP_M, SkipScene, check_depth_png, decode_depth, encode_depth,
                                            image_size, read_json_lenient, read_matrix)
from benchmark.scenes.sunrgbd.frames import (M_UPRIGHT, box_from_polygon, camera_from_extrinsics, kept_edges,
                                             layout_from_room)
from benchmark.scenes.sunrgbd.reader import (SunRgbdScene, box_instances, find_scene_folders, is_scene_folder,
                                             load_images, read_scene)
from benchmark.scenes.sunrgbd.source import ID_SEPARATOR, READER_VERSION, SunRgbdSource
from benchmark.scenes.sunrgbd.split import DEFAULT_SPLIT_FILE, SplitFile, normalise_split_path, read_split_file
from benchmark.scenes.sunrgbd.support import SupportConfig, apply_support

__all__ = [
    "DEFAULT_SPLIT_FILE", "DEPTH_CLAMP_M", "EXPORT_EXTRINSICS", "ID_SEPARATOR", "M_UPRIGHT", "READER_VERSION",
    "SkipScene", "SplitFile", "SunRgbdScene", "SunRgbdSource", "SupportConfig", "apply_support",
    "box_from_polygon", "box_instances", "camera_from_extrinsics", "check_depth_png", "decode_depth",
    "encode_depth", "export_scene", "find_scene_folders", "image_size", "is_scene_folder", "kept_edges",
    "layout_from_room", "load_images", "normalise_split_path", "read_json_lenient", "read_matrix", "read_scene",
    "read_split_file",
]
