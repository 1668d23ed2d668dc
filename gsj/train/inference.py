"""A trained supervisor as a function: ``load_for_inference(workdir) -> (cfg, apply_fn)``."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from gsj import configlib
from gsj.errors import GsjError
from gsj.models import supervisor as sup
from gsj.train import checkpoints as ck
from gsj.train import data as tdata
from gsj.train.workdir import require_workdir_family


def load_config(workdir):
    """The ConfigDict stored in ``workdir/config.json`` (GsjError if absent or unreadable)."""
    path = Path(workdir) / "config.json"
    if not path.is_file():
        raise GsjError(f"{path} does not exist: {workdir} is not a training workdir (run `gsj train "
                       "--workdir DIR` first)")
    try:
        cfg = configlib.config_from_json(path.read_text())
    except (UnicodeDecodeError, ValueError) as e:
        raise GsjError(f"{path}: not valid JSON ({e})") from e
    require_workdir_family(workdir, "supervisor")   # a cgn-train / detector workdir: one line
    return cfg


def load_params(workdir, step: int | None = None):
    """(cfg, model, params, step) of the checkpoint at ``step`` (default: the latest)."""
    cfg = load_config(workdir)
    model = sup.from_config(cfg.model)
    # The params' structure from the model alone (eval_shape: nothing runs or compiles); no optimiser
    # is built and its moments are not read (checkpoints.restore_subtree).
    shapes = jax.eval_shape(model.init, jax.random.PRNGKey(0), sup.dummy_batch(1, cfg.data.num_points,
                                                                            cfg.data.crop_size))["params"]
    target = {"params": shapes, "step": jax.ShapeDtypeStruct((), jnp.int32)}
    manager = ck.make_manager(workdir)
    try:
        restored = ck.restore_subtree(manager, target, step)
    finally:
        manager.close()
    if restored is None:
        raise GsjError(f"{Path(workdir) / 'checkpoints'} holds no checkpoint (did `gsj train` finish a step?)")
    return cfg, model, restored["params"], int(restored["step"])


def load_for_inference(workdir, step: int | None = None, *, batch_size: int | None = None):
    """(cfg, apply_fn) for the checkpoint at ``step`` (default latest) of a training workdir.

    apply_fn(batch) -> (B,) np.float32 p_overconfident = exp(log_prob[:, 1]) for a records batch
    (keys points, mask, choose, depth, grasp; bigger records are fitted as in training). One
    jitted function of a fixed batch shape: ``batch_size`` (default: the first batch's size);
    shorter batches are padded, longer ones run in chunks, so it compiles once.
    """
    cfg, model, params, _ = load_params(workdir, step)
    params = jax.device_put(params)
    forward = jax.jit(lambda p, b: jnp.exp(model.apply({"params": p}, b, train=False)[:, 1]))
    fixed = [batch_size]

    def apply_fn(batch: dict) -> np.ndarray:
        inputs = tdata.model_inputs(batch, cfg.data.num_points, cfg.data.crop_size,
                                    crop_fit=cfg.data.get("crop_fit", "center"))
        n = len(inputs["points"])
        if fixed[0] is None:
            fixed[0] = max(n, 1)
        B = fixed[0]
        out = []
        for start in range(0, n, B):
            chunk = {k: v[start:start + B] for k, v in inputs.items()}
            m = len(chunk["points"])
            if m < B:
                chunk = {k: np.concatenate([v, np.zeros((B - m,) + v.shape[1:], v.dtype)]) for k, v in chunk.items()}
            out.append(np.asarray(forward(params, chunk), np.float32)[:m])
        return np.concatenate(out) if out else np.zeros(0, np.float32)

    return cfg, apply_fn
