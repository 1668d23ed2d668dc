"""The GraspNet-1Billion format: the folder layout, its readers and writers, and its label files.

A low layer: it imports only ``gsj.atomic``, ``gsj.geometry`` and ``gsj.errors``, and every
layer that reads or writes the format (world, grasps, labels, estimators, rects, labelling,
records) imports it from here (``from gsj import graspnet``; ``graspnet.load_view(...)``).

  layout     scenes/, models/: paths, the PNG / .mat / .xml / .ply writers and readers, ``View``
             and ``load_view``, ``load_meshes``, ``check_root`` (``gsj.graspnet.layout``)
  labels_io  grasp_label/, collision_label/ and <camera>/rect/: paths, the deterministic .npz
             writer and the readers (``gsj.graspnet.labels_io``)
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
from gsj.graspnet.layout import (
    CAMERAS,
    DONE_DIR,
    FACTOR_DEPTH,
    IMAGE_KINDS,
    MAX_OBJECT_ID,
    RIGID_TOL,
    View,
    annotation_path,
    camera_dir,
    check_root,
    decode_ply,
    depth_to_mm,
    encode_annotation,
    encode_meta,
    encode_png,
    encode_ply,
    image_path,
    label_to_png_dtype,
    list_views,
    load_meshes,
    load_npy,
    load_view,
    matrix_to_quaternion,
    meta_path,
    model_path,
    observed_points,
    quaternion_to_matrix,
    read_annotation,
    read_meta,
    read_object_ids,
    read_png,
    rigid_errors,
    scene_dir,
    scene_ids,
    view_files,
    view_ids,
    write_file,
    write_png,
)
