"""forscene-bench model zoo: registered networks (see ``benchmark.registry``)."""

from baselines import cnn_rnn  # noqa: F401  (importing a model module registers its models)
from benchmark.registry import create_model, list_models, model_info, register_model
from benchmark.errors import UnknownModelError
