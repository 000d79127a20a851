"""forscene-bench: the core package (scene model, physics, dataset, evaluator, tracking).

Heavy backends (pybullet, torch, mlflow, faiss) are imported inside the modules that use them, so
``import benchmark`` and ``forscene-bench --help`` stay fast.
"""

__version__ = "0.1.0"
