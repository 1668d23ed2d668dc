"""The GraspNet-1Billion format: the folder layout, its readers and writers, and its label files.

A low layer: it imports only ``gsj.atomic``, ``gsj.geometry`` and ``gsj.errors``, and every
layer that reads or writes the format (world, grasps, labels, estimators, rects, labelling,
records) imports it from here (``from gsj import graspnet``; ``graspnet.load_view(...)``).

  layout     scenes/ and models/: where each file lies, which scenes and views exist
  files      one file at a time: the PNG / .mat / .xml / .ply / .npy writers and readers
  views      ``View`` and ``load_view`` (a whole view as arrays), ``load_meshes``, ``observed_points``
  checks     ``check_root``: every view of a root read, every pose rigid (``gsj world --check``)
  labels_io  grasp_label/, collision_label/ and <camera>/rect/: paths, the deterministic .npz
             writer and the readers
"""

from gsj.graspnet.labels_io import (
    collision_label_path,
    encode_npz,
    grasp_label_path,
    read_collision_labels,
    read_grasp_label,
    rect_path,
    scene_objects_in_table,
)
from gsj.graspnet.checks import RIGID_TOL, check_root, rigid_errors
from gsj.graspnet.files import (
    decode_ply,
    depth_to_mm,
    encode_annotation,
    encode_meta,
    encode_png,
    encode_ply,
    label_to_png_dtype,
    load_npy,
    matrix_to_quaternion,
    quaternion_to_matrix,
    read_annotation,
    read_depth,
    read_meta,
    read_png,
    write_file,
    write_png,
)
from gsj.graspnet.layout import (
    CAMERAS,
    DONE_DIR,
    FACTOR_DEPTH,
    IMAGE_KINDS,
    MAX_OBJECT_ID,
    annotation_path,
    camera_dir,
    image_path,
    list_views,
    meta_path,
    model_path,
    read_object_ids,
    scene_dir,
    scene_ids,
    view_files,
    view_ids,
)
from gsj.graspnet.views import View, load_meshes, load_view, observed_points
