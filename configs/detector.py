"""The ZF grasp-rectangle detector with reference rectangles (gsj.train.detector).

Run (after `gsj rect-prep --config configs/rects.py:quick ... --out runs/rects_quick`):
  gsj detector-train --config configs/detector.py:quick --workdir runs/det_quick \
      --config.data.records_dir=runs/rects_quick
  gsj detector-eval --workdir runs/det_quick
Training prints a progress bar with the loss, then one line
  detector-train: step S loss L (cls C, box B) | test top-1 A1 top-3 A3 (IoU > 0.25) -> DIR
and writes DIR/config.json, DIR/metrics.jsonl, TensorBoard events in DIR/tb and orbax
checkpoints in DIR/checkpoints (a second run with the same workdir resumes).
Presets (the seed's Table 1 settings on the 400x400 `rects.py:seed` records, ZF width 1,
SGD lr 1e-4 x0.1 every 40K iterations, 100K iterations):
  1s1r   1 scale  x 1 ratio  (0.5 = h/w, the shape of a grasp rectangle)
  1s3r   1 scale  x 3 ratios (0.5, 1, 2)       -- the seed's best
  3s1r   3 scales x 1 ratio
  3s3r   3 scales x 3 ratios
  quick  1s3r on the 160x160 `rects.py:quick` records, ZF width 1/4, Adam 1e-3 (x0.1 at 150),
         200 steps of batch 8 (~45 CPU-seconds; 50-80 s wall on 2 shared cores; the demo).
         Measured on the quick world: test top-1 0.82, top-3 0.93 at IoU > 0.25 (HOG+SVM 0.57 / 0.81)
  quick_1s1r, quick_3s1r, quick_3s3r   quick with the other anchor settings (Table 1 on CPU)
  tiny   quick at width 1/8 on 96x96 crops (unit tests)
Deviation, documented: no ImageNet ZF weights exist offline, so the backbone starts from He
initialisation; the CPU presets use Adam so that a from-scratch net learns in minutes.
"""

import ml_collections

_SEED_SCALE = 5.0          # 16 * 5 = 80 px base side: ratio 0.5 -> 115x60, around the 400-crop rectangles
_QUICK_SCALE = 3.0         # ratio 0.5 -> 69x36 on the 160-crop rectangles (~70x20 px)


def get_config(preset=None):
    preset = preset or "1s3r"
    c = ml_collections.ConfigDict()
    c.seed = 0
    c.batch_size = 8
    c.num_steps = 100_000
    c.log_every_steps = 100
    c.checkpoint_every_steps = 5_000
    c.keep_checkpoints = 2
    c.progress = True
    # 'jit': the batch sharded over a Mesh of every device (one device: plain jit); 'pmap': mapped
    # over the local devices with the gradients pmean-ed (gsj.train.trainer.Parallel). Same training.
    c.parallel = "jit"
    # Several processes (hosts): true (auto-detect) or a dict, e.g. --config.distributed=
    # '{"coordinator_address": "HOST:PORT", "num_processes": 2, "process_id": 0}' (as configs/supervisor.py)
    c.distributed = None

    c.data = ml_collections.ConfigDict()
    c.data.records_dir = ""
    c.data.train_split = "train"
    c.data.eval_split = "test"
    c.data.image_size = 0          # 0: the records' crop size; else crops are resized to this
    c.data.input_mode = "rgb"      # rgb, depth, rgd
    c.data.max_boxes = 32
    c.data.random_flip = True      # train-time mirror (left-right) on top of the records' copies

    c.model = ml_collections.ConfigDict()
    c.model.width = 1.0            # channel multiplier (1.0 = ZF)
    c.model.head_channels = 256

    c.anchors = ml_collections.ConfigDict()
    c.anchors.base_size = 16
    c.anchors.ratios = (0.5, 1.0, 2.0)
    c.anchors.scales = (_SEED_SCALE,)
    c.anchors.stride = 16

    c.targets = ml_collections.ConfigDict()
    c.targets.positive_iou = 0.7
    c.targets.negative_iou = 0.3
    c.targets.per_image = 256
    c.targets.positive_fraction = 0.5
    c.targets.allowed_border = -1  # -1: every anchor; >= 0: drop anchors further outside (py-faster-rcnn: 0)

    c.loss = ml_collections.ConfigDict()
    c.loss.sigma = 3.0             # smooth L1 (py-faster-rcnn rpn_loss_bbox)
    c.loss.box_weight = 1.0

    c.optim = ml_collections.ConfigDict()
    c.optim.name = "sgd"           # sgd (momentum) or adam
    c.optim.lr = 1e-4
    c.optim.momentum = 0.9
    c.optim.weight_decay = 5e-4
    c.optim.decay_every = 40_000
    c.optim.decay_factor = 0.1

    c.eval = ml_collections.ConfigDict()
    c.eval.iou_threshold = 0.25
    c.eval.max_top_n = 10
    c.eval.nms_iou = 0.7           # py-faster-rcnn RPN test NMS
    c.eval.pre_nms_top = 300
    c.eval.batch_size = 16
    c.eval.angles = 6              # rotations tried by the rotated rectangle metric (every 30 degrees)
    c.eval.fps_batches = (1, 2, 4, 8, 16, 32)

    if preset == "1s1r":
        c.anchors.ratios = (0.5,)
    elif preset == "1s3r":
        pass
    elif preset == "3s1r":
        c.anchors.ratios = (0.5,)
        c.anchors.scales = (_SEED_SCALE / 2, _SEED_SCALE, _SEED_SCALE * 2)
    elif preset == "3s3r":
        c.anchors.scales = (_SEED_SCALE / 2, _SEED_SCALE, _SEED_SCALE * 2)
    elif preset in ("quick", "tiny") or preset.startswith("quick_"):
        c.anchors.scales = (_QUICK_SCALE,)
        c.model.width = 0.25
        c.model.head_channels = 128
        c.optim.name = "adam"
        c.optim.lr = 1e-3
        c.optim.weight_decay = 0.0
        c.optim.decay_every = 150
        c.num_steps = 200
        c.log_every_steps = 25
        c.checkpoint_every_steps = 100
        c.batch_size = 8
        setting = preset[len("quick_"):] if preset.startswith("quick_") else "1s3r"
        if setting not in ("1s1r", "1s3r", "3s1r", "3s3r"):
            raise ValueError(f"unknown preset {preset!r} (quick_ + one of 1s1r, 1s3r, 3s1r, 3s3r)")
        if setting[2:] == "1r":
            c.anchors.ratios = (0.5,)
        if setting[:2] == "3s":
            c.anchors.scales = (_QUICK_SCALE / 2, _QUICK_SCALE, _QUICK_SCALE * 2)
        if preset == "tiny":
            c.model.width = 0.125
            c.model.head_channels = 64
            c.anchors.scales = (2.0,)
            c.num_steps = 150
            c.optim.decay_every = 1000
            c.log_every_steps = 50
            c.checkpoint_every_steps = 50
            c.batch_size = 4
            c.eval.batch_size = 4
            c.eval.angles = 2
            c.eval.fps_batches = (1, 2)
    else:
        raise ValueError(f"unknown preset {preset!r} (known: 1s1r, 1s3r, 3s1r, 3s3r, quick, quick_<setting>, tiny)")
    return c
