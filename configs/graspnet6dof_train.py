"""6-DOF GraspNet training (gsj.train.graspnet6dof): the VAE sampler or the grasp evaluator.

Run (on a world with dense labels: `gsj world ... --out W && gsj world-labels ... W`):
  gsj g6d-train --config configs/graspnet6dof_train.py:quick --workdir runs/g6d_vae \
      --config.network=vae --config.data.data_root=W
  gsj g6d-train --config configs/graspnet6dof_train.py:quick --workdir runs/g6d_eval \
      --config.network=evaluator --config.data.data_root=W
One resumable run per network and workdir (config.json, metrics.jsonl, tb/, checkpoints/, and
the inference export g6d.json + weights.npz the graspnet6dof estimator loads with
--config.estimator.graspnet6dof.vae=DIR_VAE --config.estimator.graspnet6dof.evaluator=DIR_EVAL).

Presets:
  paper  the paper's network (model_scale 1: PointNet++ 128 / 32 centres, FC 1024, latent 2),
         1024 object points, 1 cloud x 64 grasps a step (both implementations' num_objects_per_batch
         x num_grasps_per_object), Adam 2e-4 (the PyTorch port's lr, beta1 0.9); an accelerator job.
  quick  CPU-sized: 512 points, 64 / 16 centres, widths x 0.25, 8 clouds x 16 grasps a step.
  tiny   the unit tests' network: 128 points, 16 / 4 centres, widths x 0.125.
Training data: per view and segmented object of the world's training scenes, the object's cloud
from the CLEAN depth (data.depth: 'clean' as the paper trained; 'noisy' or 'mixed' = a fair coin
per example, the ablation), its good grasps (dense labels: force closure at friction <= data.mu
and no collision in the scene) and for the evaluator the negatives of gsj.train.graspnet6dof.
"""

import ml_collections


def get_config(preset=None):
    preset = preset or "quick"
    c = ml_collections.ConfigDict()
    c.network = "vae"              # 'vae' (the sampler) or 'evaluator'
    c.seed = 0
    c.init_from = ""               # a g6d-train workdir of the same network and sizes: start from its weights (fresh Adam)
    c.batch_size = 8               # object clouds per step (each with data.grasps_per_object grasps)
    c.max_steps = 300
    c.log_every_steps = 10
    c.checkpoint_every_steps = 100
    c.keep_checkpoints = 2
    c.eval_every_steps = 0         # > 0: the loss on the validation scenes' objects every that many steps
    c.progress = True
    c.parallel = "jit"             # 'jit' (Mesh + NamedSharding) or 'pmap'
    c.num_devices = 0              # 0 = every device

    m = c.model = ml_collections.ConfigDict()
    m.num_points = 1024            # object points per cloud (PyTorch port npoints)
    m.nclusters = 128              # SA1 centres (pointnet_nclusters)
    m.radius = 0.02                # SA1 ball (pointnet_radius)
    m.nsample = 64
    m.nclusters2 = 32
    m.radius2 = 0.04
    m.nsample2 = 128
    m.scale = 1.0                  # model_scale
    m.fc = 1024
    m.latent_size = 2              # the paper's latent
    m.depth = 0.02                 # canonical grasp depth of every grasp (metres)
    m.frame = "object"             # evaluator's cloud: 'object' (paper: object + posed gripper points) or
                                   # 'grasp' (the same cloud in the grasp's frame; not the paper's)

    d = c.data = ml_collections.ConfigDict()
    d.data_root = ""
    # () = gsj prep's split rule (test_fraction held out, val_fraction validation), with configs/prep.py's
    # fractions, so g6d-train, cgn-train and gsj prep on one world hold out the same test scenes
    d.train_scenes = ()
    d.val_scenes = ()
    d.test_fraction = 0.25
    d.val_fraction = 0.15
    d.cameras = ("kinect", "realsense")
    d.views = ()                   # () = every view
    d.depth = "clean"              # 'clean' (the paper's synthetic, noise-free data), 'noisy' or 'mixed'
    d.mu = 0.4                     # good = force closure at friction <= mu and collision-free
    d.min_object_points = 50       # fewer segmented pixels: the object is skipped (counted)
    d.grasps_per_object = 16       # grasps per cloud per step
    d.positive_fraction = 0.5      # evaluator: share of positives; the rest half bad cells, half perturbed
    d.perturb_translation_m = 0.03  # evaluator hard negatives: uniform per axis within +-this
    d.perturb_rotation_deg = 30.0  # and a rotation of at most this about a random axis
    d.hard_negative_margin_m = 0.01  # a perturbed grasp nearer than this to a good one is not a negative
    d.max_cells = 4000             # good (and bad) cells kept per object and scene (a seeded subset)
    d.workers = 1                  # input threads (a batch depends only on its step)
    # Evaluator: this share of each example's grasps are the trained VAE's own samples on the cloud
    # (data.sampler_vae, a g6d-train vae workdir), labelled by gsj's ground truth (0 = the paper's data).
    d.sampler_vae = ""
    d.sampler_fraction = 0.0
    d.sampler_width_margin_m = 0.01  # their opening: the object's extent + this (the estimator's width_margin_m)

    lo = c.loss = ml_collections.ConfigDict()
    lo.kl_weight = 0.01            # PyTorch port kl_loss_weight
    lo.confidence_weight = 1.0     # PyTorch port confidence_weight

    o = c.optim = ml_collections.ConfigDict()
    o.lr = 2e-4                    # PyTorch port lr, Adam beta1 0.9
    o.b1 = 0.9
    o.b2 = 0.999
    o.eps = 1e-8
    o.grad_clip_norm = 0.0
    o.decay_epochs = ()
    o.decay_factor = 1.0

    if preset == "paper":
        # Both implementations' defaults: num_objects_per_batch 1 x num_grasps_per_object 64 (their
        # batch_size = the product: 64 network runs a step). 32 clouds x 64 grasps (this preset until
        # session 20) is 32x that and needs ~160 GB in one step, more than an 80 GB accelerator holds.
        c.batch_size = 1
        c.data.grasps_per_object = 64
        c.max_steps = 100_000
        c.checkpoint_every_steps = 1000
    elif preset == "quick":
        m.num_points, m.nclusters, m.nclusters2, m.scale, m.fc = 512, 64, 16, 0.25, 256
        o.lr = 1e-3
    elif preset == "tiny":
        m.num_points, m.nclusters, m.nsample, m.nclusters2, m.nsample2 = 128, 16, 32, 4, 16
        m.scale, m.fc = 0.125, 64
        c.batch_size, d.grasps_per_object, c.max_steps = 4, 4, 6
        c.log_every_steps, c.checkpoint_every_steps = 1, 2
        c.progress = False
        o.lr = 1e-3
    else:
        raise ValueError(f"unknown preset {preset!r}; choose paper, quick or tiny")
    return c
