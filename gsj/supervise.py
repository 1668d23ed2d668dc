"""A trained supervisor on views without ground truth: p_overconfident of any grasps from depth + K.

    import gsj.supervise
    sup = gsj.supervise.load("runs/demo/supervisor/kinect")
    p = sup.p_overconfident(depth_m, K, grasps)     # (N,) float32; NaN: no depth near the grasp
    kept = sup.filter(depth_m, K, grasps)           # the grasps with p <= tau_p

One code path with the records: a grasp's crop is ``gsj.records.crops.view_context`` +
``view_crops`` with the crop settings (radius, P, S, seed) of the prep that wrote the
supervisor's training records (copied from their ``prep.json`` into the workdir's
``supervisor.json`` by gsj train, so the workdir alone serves), grasp i keyed by its row i (prep keys a
view's grasps by their row after NMS), and which grasps can be supervised is prep's own rule
(``gsj.records.pipeline.kept``); the network is ``gsj.train.inference.load_for_inference``,
the function ``gsj eval`` runs. So p equals ``gsj eval``'s p for the same grasps of the same
view. Only the depth image and K are read (and the label image when an estimator needs it):
never poses, models or any ground truth.

Grasps that prep would not have turned into records -- no valid depth point within radius_m
of the centre -- get p = NaN and are not kept (the supervisor never saw such a crop). A grasp
is kept iff p <= tau_p (the sweep's rule: predicted overconfident iff p > tau_p); tau_p
defaults to the validation-chosen value of the workdir's sweep, else 0.5 (the paper's argmax).

How it scales: crops are vectorised over all grasps of a view (one KD-tree query); the
forward pass is one jitted function of a fixed batch (the training batch size, as gsj eval),
so a view of any size compiles once.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from gsj import atomic, estimators, geometry
from gsj.errors import GsjError, require
from gsj.eval.predict import latest_checkpoint_step
from gsj.records import crops as crops_lib
from gsj.records import pipeline

PAPER_TAU_P = 0.5
CROP_KEYS = ("radius_m", "num_points", "crop_size", "seed")


# ----------------------------------------------------------------------------- checks (pure)

def check_grasps(grasps, source: str = "grasps", *, max_width: float | None = 0.1) -> np.ndarray:
    """(N, 17) float32 grasp array, validated (shape, NaN/inf, rotations, widths); GsjError names source."""
    from gsj.grasps.array import validate_grasps
    return validate_grasps(grasps, source=source, max_width=max_width)


#: the largest median depth (metres) taken as metres; a larger one is millimetres (or another unit)
MAX_MEDIAN_DEPTH_M = 20.0
#: focal lengths (pixels) outside this range are not a camera's
FOCAL_RANGE_PX = (1.0, 1e6)


def check_depth_scale(depth_scale, what: str = "--depth-scale") -> float:
    """depth_scale (depth units per metre) as a float; GsjError unless finite and > 0."""
    try:
        scale = float(depth_scale)
    except (TypeError, ValueError):
        raise GsjError(f"{what} {depth_scale!r}: must be a number (depth units per metre; GraspNet: 1000)") from None
    require(bool(np.isfinite(scale)) and scale > 0,
            f"{what} {depth_scale}: must be finite and > 0 (depth units per metre; GraspNet: 1000)")
    return scale


def check_K(K, source: str = "camera intrinsics K", shape: tuple[int, int] | None = None) -> np.ndarray:
    """K (3, 3) float64, or GsjError naming source: finite, bottom row (0, 0, 1), focal lengths
    positive within FOCAL_RANGE_PX and, given the image shape (H, W), a field of view between
    0.5 and 175 degrees."""
    K = np.asarray(K, dtype=np.float64)
    require(K.shape == (3, 3), f"{source}: camera intrinsics K must be a 3x3 matrix, got shape {K.shape}")
    require(bool(np.all(np.isfinite(K))), f"{source}: camera intrinsics K has non-finite values (NaN or inf)")
    require(bool(np.allclose(K[2], [0.0, 0.0, 1.0], atol=1e-6)),
            f"{source}: camera intrinsics K's last row must be (0, 0, 1), got {K[2].tolist()}")
    fx, fy = K[0, 0], K[1, 1]
    lo, hi = FOCAL_RANGE_PX
    require(lo <= fx <= hi and lo <= fy <= hi,
            f"{source}: camera intrinsics K's focal lengths fx = {fx:g}, fy = {fy:g} pixels are outside "
            f"[{lo:g}, {hi:g}]: not a camera's K (fx, fy are K[0, 0], K[1, 1] in pixels)")
    if shape is not None:
        H, W = shape
        fov = np.degrees(2 * np.arctan2([W / 2, H / 2], [fx, fy]))
        require(bool(np.all((fov >= 0.5) & (fov <= 175.0))),
                f"{source}: camera intrinsics K's focal lengths fx = {fx:g}, fy = {fy:g} pixels give a "
                f"{fov[0]:.3g} x {fov[1]:.3g} degree field of view on a {W}x{H} image: not this camera's K")
    return K


def check_depth_and_K(depth_m, K, source: str = "depth image", *, depth_scale=None,
                      K_source: str = "camera intrinsics K") -> tuple[np.ndarray, np.ndarray]:
    """(depth_m (H, W) float32 metres, K (3, 3) float64), or GsjError when either is not usable.

    depth_m: float metres, 0 (or NaN) = no reading; with depth_scale (depth units per metre,
    1000 for millimetres) any numeric dtype, divided by it. An integer depth without
    depth_scale, or one whose median valid value exceeds MAX_MEDIAN_DEPTH_M (millimetres
    given as metres), is refused; so is a depth without any valid pixel. A camera's principal
    point lies near its image centre; a K whose (cx, cy) is farther than a quarter of the image
    from the centre of this depth image belongs to another image size.
    """
    depth_m = np.asarray(depth_m)
    require(depth_m.ndim == 2 and depth_m.size > 0, f"{source}: depth must be one (H, W) image, got shape {depth_m.shape}")
    if depth_scale is not None:
        require(depth_m.dtype.kind in "uif", f"{source}: depth has dtype {depth_m.dtype}, not a number")
        depth_m = depth_m.astype(np.float32) / np.float32(check_depth_scale(depth_scale, "depth_scale"))
    else:
        require(depth_m.dtype.kind == "f",
                f"{source}: depth has dtype {depth_m.dtype}: a float depth in metres is expected (an integer depth "
                "image is usually millimetres: divide it by 1000, or pass depth_scale=1000)")
    valid = np.isfinite(depth_m) & (depth_m > 0)
    require(bool(valid.any()), f"{source}: depth has no valid pixel (every value is 0, negative or not finite): "
                               "nothing can be supervised; give a depth image with readings")
    med = float(np.median(depth_m[valid]))
    require(med <= MAX_MEDIAN_DEPTH_M,
            f"{source}: median depth {med:g} over the valid pixels is not metres (over {MAX_MEDIAN_DEPTH_M:g}: "
            "millimetres?): divide the depth by 1000, or pass depth_scale (--depth-scale: depth units per metre)")
    H, W = depth_m.shape
    K = check_K(K, K_source, (H, W))
    cx, cy = K[0, 2], K[1, 2]
    require(abs(cx - (W - 1) / 2) <= W / 4 and abs(cy - (H - 1) / 2) <= H / 4,
            f"{source} is {W}x{H} but K's principal point is ({cx:.1f}, {cy:.1f}), far from its centre: K "
            "belongs to another image size (give the K of the camera that took this depth image)")
    return depth_m.astype(np.float32, copy=False), K


def check_in_frame(grasps: np.ndarray, K: np.ndarray, shape: tuple[int, int], source: str = "grasps") -> None:
    """GsjError when a grasp centre is behind the camera or projects outside the (H, W) frame.

    The estimator's grasps sit on the observed surface, so their centres are in the image;
    one that is not comes from another camera's frame (or another view).
    """
    if len(grasps) == 0:
        return
    uv, z = geometry.project(np.asarray(grasps, np.float64)[:, 13:16], K)
    H, W = shape
    inside = (z > 0) & np.all(np.isfinite(uv), axis=1) & (uv[:, 0] > -0.5) & (uv[:, 0] < W - 0.5) \
        & (uv[:, 1] > -0.5) & (uv[:, 1] < H - 0.5)
    if not inside.all():
        i = int(np.flatnonzero(~inside)[0])
        raise GsjError(f"{source}: {int((~inside).sum())} of {len(grasps)} grasp centres are behind the camera or "
                       f"outside the {W}x{H} frame of this view (row {i} projects to ({uv[i, 0]:.0f}, {uv[i, 1]:.0f}), "
                       f"z = {z[i]:.3f} m): the grasps are in another camera's frame; give this camera's grasps")


def check_tau_p(tau_p) -> float:
    tau = float(tau_p)
    require(np.isfinite(tau) and 0.0 <= tau <= 1.0, f"tau_p = {tau_p}: must be a probability in [0, 1]")
    return tau


def keep_mask(p: np.ndarray, tau_p: float) -> np.ndarray:
    """(N,) bool: supervised (p not NaN) and not predicted overconfident (p <= tau_p)."""
    p = np.asarray(p, np.float32)
    return ~np.isnan(p) & (p <= np.float32(tau_p))


# ----------------------------------------------------------------------------- the operating point

def chosen_tau_p(workdir) -> tuple[float, str]:
    """(tau_p, where it came from): the workdir's validation-chosen tau_p, else the paper's 0.5.

    Reads WORKDIR/sweep/sweep.json: a validation-chosen point is ``chosen: {tau_p, split}`` with
    split 'val'/'validation' (or ``chosen_tau_p`` with ``chosen_split`` 'val'). A tau_p chosen
    on the test split is not used (it would be tuned on the data it is reported on).
    """
    path = Path(workdir) / "sweep" / "sweep.json"
    if not path.is_file():
        return PAPER_TAU_P, f"the paper's argmax rule ({path} does not exist: no sweep)"
    try:
        sj = json.loads(path.read_text())
    except ValueError as e:
        raise GsjError(f"{path}: not valid JSON ({e}); rerun gsj sweep --workdir {workdir}") from e
    candidates = []
    ch = sj.get("chosen")
    if isinstance(ch, dict):
        candidates.append((ch.get("tau_p"), ch.get("split"), "chosen"))
    if "chosen_tau_p" in sj:
        candidates.append((sj.get("chosen_tau_p"), sj.get("chosen_split", sj.get("choice_split")), "chosen_tau_p"))
    for tau, split, key in candidates:
        if tau is not None and str(split).lower() in ("val", "validation"):
            return check_tau_p(tau), f"validation-chosen, {path} key {key!r}"
    return PAPER_TAU_P, f"the paper's argmax rule ({path} holds no validation-chosen tau_p)"


# ----------------------------------------------------------------------------- the supervisor

@dataclasses.dataclass
class Supervisor:
    """A loaded supervisor: crop settings of its records, the jitted forward, the default tau_p."""

    workdir: Path
    cfg: object            # the training ConfigDict (config.json)
    apply_fn: object       # records batch -> (B,) p (gsj.train.inference.load_for_inference)
    crop: dict             # radius_m, num_points, crop_size, seed of the records' prep
    prep: dict             # the records' prep.json config (estimator, NMS, camera, ...)
    splits: dict           # the records' split -> [[scene, view], ...]
    camera: str
    tau_p: float
    tau_p_source: str
    batch_size: int

    def crops(self, depth_m, K, grasps) -> dict:
        """The records' crops of grasps (N, 17) on one view (depth_m (H, W) m, K (3, 3)).

        Returns crops.view_crops' dict (points, mask, choose, depth, count, centre_uv, in_front)
        plus grasp (N, 17) float32 and supervised (N,) bool (prep's ``kept`` rule).
        """
        g = np.asarray(grasps, np.float32).reshape(-1, 17)
        context = crops_lib.view_context(depth_m, K)
        c = crops_lib.view_crops(context, g, radius_m=self.crop["radius_m"], num_points=self.crop["num_points"],
                                 crop_size=self.crop["crop_size"], seed=self.crop["seed"],
                                 grasp_keys=np.arange(len(g), dtype=np.int64))
        c["grasp"] = g
        c["supervised"] = pipeline.kept(c)
        return c

    def forward(self, inputs: dict) -> np.ndarray:
        """(B,) float32 p_overconfident of model inputs (points, mask, choose, depth, grasp)."""
        return np.asarray(self.apply_fn(inputs), np.float32)

    def p_overconfident(self, depth_m, K, grasps, *, depth_scale: float | None = None) -> np.ndarray:
        """(N,) float32 p_overconfident of grasps (N, 17) on a view; NaN where prep keeps no record.

        depth_m: (H, W) float metres (0 = no reading); or, with depth_scale (units per metre,
        1000 for GraspNet's uint16 millimetres), the raw depth image.
        """
        g = check_grasps(grasps)
        depth_m, K = check_depth_and_K(depth_m, K, depth_scale=depth_scale)
        check_in_frame(g, K, depth_m.shape)
        c = self.crops(depth_m, K, g)
        p = np.full(len(g), np.nan, np.float32)
        sel = np.flatnonzero(c["supervised"])
        if len(sel):
            p[sel] = self.forward({k: c[k][sel] for k in ("points", "mask", "choose", "depth", "grasp")})
        return p

    def filter(self, depth_m, K, grasps, tau_p: float | None = None, *, depth_scale: float | None = None) -> np.ndarray:
        """The grasps (M, 17) float32 with p_overconfident <= tau_p (default: self.tau_p), in input order."""
        g = check_grasps(grasps)
        tau = self.tau_p if tau_p is None else check_tau_p(tau_p)
        return g[keep_mask(self.p_overconfident(depth_m, K, g, depth_scale=depth_scale), tau)]


def _read_prep(records_dir: Path, workdir: Path) -> dict:
    marker = records_dir / "prep.json"
    require(marker.is_file(), f"{marker} does not exist: the supervisor in {workdir} needs the prep.json of its "
            f"training records (config.json key data.records_dir) for the crop settings; pass --records-dir DIR "
            "where that records directory now is")
    try:
        meta = json.loads(marker.read_text())
    except ValueError as e:
        raise GsjError(f"{marker}: not valid JSON ({e}); rerun gsj prep") from e
    cfg = meta.get("config", {})
    missing = [k for k in CROP_KEYS if k not in cfg]
    require(not missing, f"{marker}: its config lacks {missing}: not written by gsj prep")
    return meta


def _read_inference_info(workdir: Path) -> dict | None:
    """workdir/supervisor.json (written by gsj train: the crop settings of its records), or None."""
    from gsj.train.loop import INFERENCE_INFO
    path = workdir / INFERENCE_INFO
    if not path.is_file():
        return None
    try:
        info = json.loads(path.read_text())
    except (UnicodeDecodeError, ValueError) as e:
        raise GsjError(f"{path}: not valid JSON ({e}); it is written by gsj train: retrain, or remove it and pass "
                       "--records-dir DIR (the training records, whose prep.json has the crop settings)") from e
    crop = info.get("crop") if isinstance(info, dict) else None
    require(crop is None or (isinstance(crop, dict) and all(k in crop for k in CROP_KEYS)),
            f"{path}: its crop lacks one of {list(CROP_KEYS)}; retrain, or remove it and pass --records-dir DIR")
    return info


def load(workdir, *, step: int | None = None, records_dir=None, tau_p: float | None = None) -> Supervisor:
    """The trained supervisor of a ``gsj train`` workdir (checkpoint ``step``, default the latest).

    The crop settings come from the workdir's supervisor.json (written at train time); only
    for a workdir without it, or when ``records_dir`` is given, from the training records'
    prep.json (default: config.json's data.records_dir). tau_p: the operating point (default: the
    sweep's validation-chosen tau_p, else 0.5).
    """
    from gsj.train import inference
    workdir = Path(workdir)
    require(workdir.is_dir(), f"supervisor workdir {workdir} does not exist (train one with gsj train --workdir DIR)")
    cfg = inference.load_config(workdir)
    ok = "data" in cfg and "model" in cfg and "mode" in cfg.model and "num_points" in cfg.data
    require(ok, f"{workdir / 'config.json'} is not a supervisor's training config (no data.num_points / model.mode): "
            "give the workdir of `gsj train --config configs/supervisor.py:...`")
    require(str(cfg.data.source) == "records",
            f"{workdir} was trained on data.source={cfg.data.source!r}, not on gsj prep records: its inputs have no "
            "crop settings of a real view; train on records to filter views")
    require(latest_checkpoint_step(workdir) is not None,
            f"{workdir / 'checkpoints'} holds no checkpoint: not a trained supervisor (run gsj train --workdir {workdir})")
    info = _read_inference_info(workdir)
    if info is not None and info.get("crop") and records_dir is None:
        crop, pcfg = info["crop"], info.get("prep") or {}
        splits, camera = info.get("splits", {}), str(info.get("camera", ""))
    else:   # a workdir trained before supervisor.json existed, or --records-dir given: the records' prep.json
        meta = _read_prep(Path(str(records_dir or cfg.data.records_dir)), workdir)
        pcfg = meta["config"]
        crop, splits, camera = {k: pcfg[k] for k in CROP_KEYS}, meta.get("splits", {}), str(meta.get("camera", pcfg.get("camera", "")))
    _, apply_fn = inference.load_for_inference(workdir, step, batch_size=int(cfg.batch_size))
    if tau_p is None:
        tau, source = chosen_tau_p(workdir)
    else:
        tau, source = check_tau_p(tau_p), "given"
    return Supervisor(workdir=workdir, cfg=cfg, apply_fn=apply_fn, crop={k: crop[k] for k in CROP_KEYS},
                      prep=pcfg, splits=splits, camera=camera,
                      tau_p=tau, tau_p_source=source, batch_size=int(cfg.batch_size))


# ----------------------------------------------------------------------------- reading a view (I/O edge)

class SensorView:
    """What a robot has of one view: depth (metres), K, and the label image only when read.

    Quacks like ``gsj.graspnet.View`` for the estimators (depth_m, label, K, scene,
    camera, view); ``label`` reads its PNG on first use, so an estimator that never needs
    it never reads it. No poses, models or ground truth.
    """

    def __init__(self, depth_m, K, *, label_path=None, scene=-1, camera="", view=-1, root=None):
        self.depth_m, self.K = depth_m, K
        self.scene, self.camera, self.view, self.root = int(scene), str(camera), int(view), root
        self._label_path, self._label = label_path, None

    @property
    def shape(self):
        return tuple(self.depth_m.shape)

    @property
    def label(self) -> np.ndarray:
        if self._label is None:
            require(self._label_path is not None,
                    "this estimator needs the view's label (segmentation) image, which a bare capture lacks: "
                    "give --grasps G.npy, or a --data-root view with its label/%04d.png")
            from gsj.graspnet import read_png
            lab = read_png(self._label_path, what="label image")
            require(lab.ndim == 2 and lab.shape == self.shape,
                    f"{self._label_path}: label image must be one {self.shape[1]}x{self.shape[0]} channel, "
                    f"got shape {lab.shape}")
            self._label = lab.astype(np.int32)
        return self._label


def read_depth_png(path, depth_scale: float = 1000.0) -> np.ndarray:
    """A uint16 depth PNG -> (H, W) float32 metres (value / depth_scale, 0 = no reading)."""
    from gsj.graspnet import read_png
    scale = check_depth_scale(depth_scale)
    img = read_png(path, what="depth image")
    require(img.ndim == 2 and img.dtype == np.uint16,
            f"{path}: depth image must be a single-channel uint16 PNG, got shape {img.shape} dtype {img.dtype}")
    require(bool(np.any(img > 0)), f"{path}: depth image has no valid pixel (every value is 0): nothing can be "
                                   "supervised; give a depth image with readings")
    return img.astype(np.float32) / np.float32(scale)


def read_K(path) -> np.ndarray:
    """A (3, 3) camera matrix from a .npy (GraspNet's camK.npy) or a text file of 9 numbers."""
    path = Path(path)
    require(path.is_file(), f"{path}: camera intrinsics (K) file is missing")
    try:
        K = np.load(path, allow_pickle=False) if path.suffix == ".npy" else np.loadtxt(path)
    except Exception as e:
        raise GsjError(f"{path}: camera intrinsics are not a readable .npy / text 3x3 matrix ({e})") from e
    K = np.asarray(K)
    require(K.size == 9 and K.dtype.kind in "uif", f"{path}: camera intrinsics must be a 3x3 matrix of numbers, "
                                                   f"got shape {K.shape} dtype {K.dtype}")
    return check_K(K.astype(np.float64).reshape(3, 3), str(path))


def read_capture(depth_path, K_path, depth_scale: float = 1000.0, label_path=None) -> SensorView:
    """A bare capture (depth PNG + K file) as a SensorView, depth and K checked against each other."""
    depth_m, K = check_depth_and_K(read_depth_png(depth_path, depth_scale), read_K(K_path), str(depth_path),
                                   K_source=str(K_path))
    return SensorView(depth_m, K, label_path=label_path)


def read_view(root, scene: int, camera: str, view: int, depth_scale: float = 1000.0) -> SensorView:
    """One view of a GraspNet-1Billion layout, as a robot has it: depth/%04d.png and camK.npy only.

    depth_scale: depth units per metre (GraspNet's factor_depth, 1000); meta/*.mat is not read.
    """
    from gsj import graspnet
    root = Path(root)
    require((root / "scenes").is_dir(), f"data root {root} has no 'scenes' directory: not a GraspNet-1Billion layout")
    require(camera in graspnet.CAMERAS, f"camera {camera!r} is not one of {', '.join(graspnet.CAMERAS)}")
    cdir = graspnet.camera_dir(root, scene, camera)
    dpath = graspnet.image_path(root, scene, camera, "depth", view)
    require(dpath.is_file(), f"{dpath}: depth image of scene {scene} {camera} view {view} is missing")
    depth_m, K = check_depth_and_K(read_depth_png(dpath, depth_scale), read_K(cdir / "camK.npy"), str(dpath),
                                   K_source=str(cdir / "camK.npy"))
    return SensorView(depth_m, K, label_path=graspnet.image_path(root, scene, camera, "label", view),
                      scene=scene, camera=camera, view=view, root=root)


def estimate_as_prep(sup: Supervisor, view: SensorView, estimator_cfg) -> tuple[np.ndarray, int]:
    """Grasps of an estimator on a view, as gsj prep makes them: the per-view seed of the records'
    prep (when the view has a scene and number), pose NMS and cap with the prep's settings.

    Returns (grasps (N, 17) float32 in descending score order, number estimated before NMS).
    """
    from gsj.grasps.nms import nms_grasps
    est = estimators.make_estimator(None, estimator_cfg)
    if view.scene >= 0 and view.view >= 0:
        seed = pipeline.view_seed(int(sup.prep["seed"]), view.scene, view.camera or sup.camera, view.view)
    else:
        seed = int(estimator_cfg.get("seed", 0))
    g = np.asarray(est(view, np.random.default_rng(seed)), np.float32).reshape(-1, 17)
    n = len(g)
    if n:
        g = g[nms_grasps(g, sup.prep.get("nms_translation_m", 0.03), sup.prep.get("nms_rotation_deg", 30.0))]
    cap = int(sup.prep.get("max_grasps", 0))
    if cap > 0:
        g = g[:cap]
    return g, n


def save_scores(path, p: np.ndarray, kept: np.ndarray, tau_p: float, *, grasps: np.ndarray | None = None) -> None:
    """Writes p per input grasp (npz, atomic): p_overconfident (N,) float32 (NaN: not supervised),
    kept (N,) bool, supervised (N,) bool, tau_p 0-d float32 [, grasp (N, 17)]."""
    arrays = dict(p_overconfident=np.asarray(p, np.float32), kept=np.asarray(kept, bool),
                  supervised=~np.isnan(np.asarray(p, np.float32)), tau_p=np.float32(tau_p))
    if grasps is not None:
        arrays["grasp"] = np.asarray(grasps, np.float32)
    atomic.save_npz(path, **arrays)


def plot_filtered(path, view: SensorView, grasps: np.ndarray, p: np.ndarray, tau_p: float, *, title: str = "") -> None:
    """PNG of the grippers over the depth image, coloured by p: green kept (p <= tau_p), red rejected,
    grey not supervised (no depth near the grasp)."""
    from gsj.estimators.plot import plot_grasps_on_depth
    plot_grasps_on_depth(path, view.depth_m, view.K, grasps, title=title, values=np.asarray(p, np.float64),
                         values_label="p_overconfident", values_centre=float(tau_p))


# ----------------------------------------------------------------------------- a dump folder (I/O edge)

DUMP_MARKER = "filter.json"


def _dump_file(rel: str) -> bool:
    """A name filter_dump writes: scene_%04d/<camera>/%04d.npy (kept grasps) or .npz (scores)."""
    import re
    return re.fullmatch(r"scene_\d{4}/[a-z]+/\d{4}\.np[yz]", rel) is not None


def check_dump_outputs(dump_dir, data_root, out_dir, scores_dir=None, *, inputs=()) -> None:
    """GsjError before anything is written when filter_dump's outputs are not safe to write:
    out_dir / scores_dir overlapping the dump, the data root's scenes, ``inputs`` ((label, path)
    pairs) or each other; or an existing folder holding anything gsj filter did not write there."""
    ins = [("--dump", dump_dir), ("--data-root", None if data_root is None else Path(data_root) / "scenes"), *inputs]
    atomic.check_io_paths(ins, [("--out", out_dir, "dir"), ("--scores", scores_dir, "dir")])
    for d, what in ((out_dir, "--out"), (scores_dir, "--scores")):
        if d is not None:
            atomic.check_replaceable_dir(d, DUMP_MARKER, what=what, command="gsj filter", known=_dump_file)


def dump_views(dump_dir, camera: str) -> list[tuple[int, int]]:
    """(scene, view) pairs of a graspnet-baseline dump folder DIR/scene_%04d/<camera>/%04d.npy, sorted."""
    import re
    dump_dir = Path(dump_dir)
    require(dump_dir.is_dir(), f"dump folder {dump_dir} does not exist")
    out = []
    for sd in dump_dir.iterdir():
        m = re.fullmatch(r"scene_(\d{4})", sd.name)
        if m and (sd / camera).is_dir():
            out += [(int(m.group(1)), int(f.stem)) for f in (sd / camera).iterdir()
                    if re.fullmatch(r"\d{4}\.npy", f.name)]
    require(bool(out), f"dump folder {dump_dir} holds no scene_%04d/{camera}/%04d.npy grasp files")
    return sorted(out)


def _root_views(root, scene: int, camera: str) -> set[int]:
    """Views of one scene in a data root that have a depth image."""
    import re

    from gsj import graspnet
    d = graspnet.camera_dir(root, scene, camera) / "depth"
    return {int(f.name[:4]) for f in d.iterdir() if re.fullmatch(r"\d{4}\.png", f.name)} if d.is_dir() else set()


def filter_dump(sup: Supervisor, dump_dir, data_root, camera: str, out_dir, *, scores_dir=None,
                depth_scale: float = 1000.0, progress: bool = True) -> dict:
    """Filters every view of a dump folder into the same layout under out_dir (written whole, then renamed).

    A view of a dumped scene that the data root has but the dump lacks, or that cannot be read
    or filtered, is reported in ``problems`` and the others go on. Returns dict(views, grasps,
    kept, problems [str]). scores_dir: also p per input grasp, scene_%04d/<camera>/%04d.npz.
    """
    import shutil

    from tqdm import tqdm

    from gsj.grasps.array import load_grasps, save_grasps
    dump_dir, out_dir = Path(dump_dir), Path(out_dir)
    scores_dir = Path(scores_dir) if scores_dir else None
    check_depth_scale(depth_scale)
    check_dump_outputs(dump_dir, data_root, out_dir, scores_dir)
    views = dump_views(dump_dir, camera)
    problems = []
    for scene in sorted({s for s, _ in views}):
        have = {v for s, v in views if s == scene}
        lost = sorted(_root_views(data_root, scene, camera) - have)
        if lost:
            problems.append(f"scene {scene} views {lost} missing from the dump "
                            f"(no {dump_dir}/scene_{scene:04d}/{camera}/%04d.npy)")
    tmp_out = atomic.temp_dir_beside(out_dir)
    tmp_scores = atomic.temp_dir_beside(scores_dir) if scores_dir else None
    n_views = n_grasps = n_kept = 0
    per_view = {}
    try:
        for scene, view in tqdm(views, desc="filter", unit="view", disable=not progress):
            rel = Path(f"scene_{scene:04d}") / camera / f"{view:04d}.npy"
            try:
                v = read_view(data_root, scene, camera, view, depth_scale)
                g = load_grasps(dump_dir / rel)
                check_in_frame(g, v.K, v.shape, source=str(dump_dir / rel))
                p = sup.p_overconfident(v.depth_m, v.K, g)
            except GsjError as e:
                problems.append(f"scene {scene} view {view}: {e}")
                continue
            keep = keep_mask(p, sup.tau_p)
            save_grasps(tmp_out / rel, g[keep])
            if tmp_scores is not None:
                save_scores((tmp_scores / rel).with_suffix(".npz"), p, keep, sup.tau_p)
            n_views, n_grasps, n_kept = n_views + 1, n_grasps + len(g), n_kept + int(keep.sum())
            per_view[f"{scene}/{view}"] = dict(grasps=len(g), supervised=int((~np.isnan(p)).sum()),
                                               kept=int(keep.sum()))
        summary = dict(workdir=str(sup.workdir), dump=str(dump_dir), data_root=str(data_root), camera=camera,
                       tau_p=sup.tau_p, tau_p_source=sup.tau_p_source, views=n_views, grasps=n_grasps,
                       kept=n_kept, problems=problems, per_view=per_view)
        for tmp, final in ((tmp_out, out_dir), (tmp_scores, scores_dir)):
            if tmp is None:
                continue
            atomic.write_json(tmp / DUMP_MARKER, dict(summary, **{atomic.MANIFEST_KEY: atomic.folder_manifest(tmp)}))
            with atomic.atomic_path(final) as t:
                tmp.rename(t)
    finally:
        for tmp in (tmp_out, tmp_scores):
            if tmp is not None and tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
    return summary
