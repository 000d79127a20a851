"""forscene-bench: the core package, one sub-package per stage (scenes, sim, labels, data, inputs, train, eval),
plus tracking, the model registry and the command line.

Heavy backends (pybullet, torch, Lightning, mlflow) are imported inside the modules that use them, so
``import benchmark`` and ``forscene-bench --help`` stay fast.
"""

__version__ = "0.1.0"
