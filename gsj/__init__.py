"""gsj: grasp supervision in JAX.

Layers (a module imports only from layers above it): geometry, graspnet, world, grasps,
labels, estimators, rects, labelling, records, models, train, eval, supervise, cli, demo.
``errors``, ``atomic``, ``configlib``, ``beamlib``, ``testhooks`` and ``commands`` are shared
utilities usable from any layer. ``tests/test_import_graph.py`` holds the code to this: no module
or package cycle, the layer order, no import of ``gsj.cli`` outside the CLI and the demo.

Imports of gsj modules sit at the top of a module. A function-level one is left only for
start-up time (the imported module loads a third-party library the importer does not: jax /
flax / orbax, apache_beam, tensorflow_datasets, dask, trimesh / embreex, cv2 / scipy,
ml_collections; the CLI imports only the chosen command), for an optional extra (``try:
... except ImportError``), or where a test replaces the function (``train.data._records_module``).
"""

__version__ = "0.1.0"
