"""The TFDS builder of the overconfidence records (ArrayRecord shards, generated on Apache Beam).

``OverconfidenceBuilder`` is a ``tfds.core.GeneratorBasedBuilder``; its ``_generate_examples``
returns a Beam pipeline ``Create(views) | FlatMap(pipeline.view_examples)``, so the same
builder runs on the local DirectRunner (multi-processing) or any Beam runner. One builder
config per (camera, estimator); its version carries the schema version (major). Records are
keyed by (scene, view, grasp) and written unshuffled, i.e. sorted by key. No TensorFlow needed.

Shard bytes are a function of the records alone (the same in every process): TFDS serialises
each record as a ``tf.train.Example`` whose features are a protobuf map, and protobuf writes a
map in its hash-table order unless asked for ``deterministic=True``; the upb backend seeds that
hash from a memory address, so the order (and the shard bytes) changed from process to process.
``DeterministicExampleWriter`` (TFDS's hook for custom writers) re-serialises each record with
sorted map keys before it reaches the ArrayRecord file.

Layout under ``<out>/tfds``: ``gsj_overconfidence/<camera>_<estimator>/<version>/`` holding
``gsj_overconfidence-<split>.array_record-<i>-of-<n>``, ``dataset_info.json``, ``features.json``.
"""

from __future__ import annotations

import functools
import json

import tensorflow_datasets as tfds
from tensorflow_datasets.core import writer as tfds_writer
from tensorflow_datasets.proto import tf_example_pb2

# The local runner, the time-flush fix and the options check live in gsj.beamlib (world-labels
# runs its pipelines the same way); the names stay importable from here.
from gsj.beamlib import DASK_RUNNER_NAMES, FnApiDirectRunner, check_beam_options, no_time_flush  # noqa: F401
from gsj.errors import GsjError
from gsj.records import pipeline, schema

NAME = "gsj_overconfidence"
VERSION = f"{schema.SCHEMA_VERSION}.0.0"


class OverconfidenceConfig(tfds.core.BuilderConfig):
    """One dataset: a camera and an estimator, plus the prep config that made it (JSON)."""

    def __init__(self, *, prep_json: str, out_dir: str, fingerprint: str,
                 splits: dict[str, list[tuple[int, int]]], **kwargs):
        super().__init__(**kwargs)
        self.prep_json, self.out_dir, self.fingerprint = prep_json, str(out_dir), fingerprint
        self.splits = {k: [tuple(int(x) for x in sv) for sv in v] for k, v in splits.items()}


def config_name(cfg: dict) -> str:
    est = "synthetic" if cfg["source"] == "synthetic" else cfg["estimator"]["name"]
    return f"{cfg['camera']}_{est}"


def make_config(cfg: dict, out_dir, fingerprint: str, splits) -> OverconfidenceConfig:
    return OverconfidenceConfig(
        name=config_name(cfg), version=VERSION,
        description=(f"overconfidence records of camera {cfg['camera']}, estimator {config_name(cfg).split('_', 1)[1]}, "
                     f"P={cfg['num_points']}, S={cfg['crop_size']}, radius {cfg['radius_m']} m"),
        prep_json=json.dumps(cfg, sort_keys=True, default=list), out_dir=out_dir, fingerprint=fingerprint,
        splits=splits)


def canonical_example_bytes(serialized: bytes) -> bytes:
    """A serialised ``tf.train.Example`` with its feature map in sorted key order (same record, same bytes)."""
    return tf_example_pb2.Example.FromString(serialized).SerializeToString(deterministic=True)


class DeterministicExampleWriter(tfds_writer.ExampleWriter):
    """TFDS's example writer, with every record re-serialised by ``canonical_example_bytes``."""

    def write(self, path, examples):
        return super().write(path, ((key, canonical_example_bytes(ex)) for key, ex in examples))


class _LocalDatasetInfo(tfds.core.DatasetInfo):
    """DatasetInfo of a dataset that is never on TFDS's GCS bucket.

    TFDS's ``initialize_from_bucket`` (called for every builder without a dataset_info.json yet)
    makes a ``tmp*tfds`` directory in TMPDIR and, with GCS disabled, returns without removing it:
    one leftover per prep.
    """

    def initialize_from_bucket(self) -> None:
        pass


class OverconfidenceBuilder(tfds.core.GeneratorBasedBuilder):
    """Overconfidence supervisor records (one per estimated grasp after NMS)."""

    name = NAME
    VERSION = tfds.core.Version(VERSION)
    RELEASE_NOTES = {str(VERSION): f"schema version {schema.SCHEMA_VERSION}"}
    BUILDER_CONFIGS = []  # made per prep (make_config); pass config=...

    # TFDS finds a builder's file through importlib_resources (not installed here) when the
    # builder lives in a package; the file itself is all it needs (no checksums, no downloads).
    @tfds.core.utils.classproperty
    @classmethod
    def code_path(cls):
        from etils import epath
        return epath.Path(__file__)

    # gsj prep reports progress and the result itself.
    def _log_download_bytes(self) -> None:
        pass

    def _log_download_done(self) -> None:
        pass

    def _example_writer(self) -> tfds_writer.ExampleWriter:
        return DeterministicExampleWriter(file_format=self.info.file_format)

    def _info(self) -> tfds.core.DatasetInfo:
        cfg = json.loads(self.builder_config.prep_json)
        return _LocalDatasetInfo(
            builder=self,
            description=("Estimated grasps with ground truth (collision, empty, min friction) and crops "
                         "of the observed depth: points in the grasp frame and an S x S depth crop."),
            features=schema.features(cfg["num_points"], cfg["crop_size"]),
            disable_shuffling=True,
            metadata=tfds.core.MetadataDict(schema_version=schema.SCHEMA_VERSION, camera=cfg["camera"],
                                            fingerprint=self.builder_config.fingerprint),
        )

    def _split_generators(self, dl_manager, pipeline=None):
        del dl_manager, pipeline
        return {split: self._generate_examples(views) for split, views in self.builder_config.splits.items()}

    def _generate_examples(self, views):
        import apache_beam as beam
        bc = self.builder_config
        fn = functools.partial(pipeline.view_examples, bc.prep_json, bc.out_dir, bc.fingerprint)
        return beam.Create([list(v) for v in views]) | beam.Reshuffle() | beam.FlatMap(fn)


def local_runner(options):
    """The runner instance for ``options``: ``FnApiDirectRunner`` for ``--runner=DirectRunner`` (the
    default), ``gsj.records.dask_runner.GsjDaskRunner`` for ``--runner=DaskRunner``, else Beam's
    runner of that name (a name Beam does not know, or one whose extra is missing: one line)."""
    from apache_beam.options.pipeline_options import StandardOptions
    runner = options.view_as(StandardOptions).runner
    if runner in (None, "DirectRunner", "SwitchingDirectRunner"):
        return FnApiDirectRunner()
    if runner in DASK_RUNNER_NAMES:
        try:
            import dask.distributed  # noqa: F401
        except ImportError as e:
            raise GsjError(f"--runner={runner} needs dask and distributed ({e}); install them with "
                           "pip install 'gsj[dask]'") from e
        from gsj.records.dask_runner import GsjDaskRunner
        return GsjDaskRunner()
    from apache_beam.runners.runner import create_runner
    try:
        return create_runner(runner)
    except (ValueError, ImportError) as e:  # Beam: "Unexpected pipeline runner: ..." / a missing extra
        raise GsjError(f"--runner={runner}: Beam cannot create this runner ({str(e).splitlines()[0]}); use "
                       "DirectRunner (the default), DaskRunner (pip install 'gsj[dask]') or a runner Beam "
                       "names, e.g. FlinkRunner, SparkRunner, PortableRunner") from e



