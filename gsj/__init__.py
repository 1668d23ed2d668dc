"""gsj: grasp supervision in JAX.

Layers (a module imports only from layers above it): geometry, graspnet, world, grasps,
labels, estimators, rects, labelling, records, models, train, eval, supervise, cli, demo.
``errors``, ``atomic``, ``configlib``, ``beamlib``, ``testhooks`` and ``commands`` are shared
utilities usable from any layer. ``tests/test_import_graph.py`` holds the code to this: no module
or package cycle, the layer order, no import of ``gsj.cli`` outside the CLI and the demo.
"""

__version__ = "0.1.0"
