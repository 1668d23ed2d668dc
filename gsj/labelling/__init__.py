"""The Beam labellers of a generated world: GraspNet-1Billion's label files written from its meshes.

  world_labels  grasp_label/ (one unit per model) and collision_label/ (one per scene), resumable,
                checked before anything is written (``gsj world-labels``)
  rect_labels   the third stage: every view's <camera>/rect/%04d.npy from the dense labels

They sit below the layers they use (graspnet, world, grasps, labels, rects) and above records;
the file formats themselves (paths, the .npz writer, the readers) are ``gsj.graspnet.labels_io``.
"""
