"""forscene-bench model zoo: registered networks (see ``baselines.registry``)."""

from baselines import cnn_rnn  # noqa: F401  (importing a model module registers its models)
from baselines.registry import (  # noqa: F401
    UnknownModelError,
    create_model,
    list_models,
    model_info,
    register_model,
)
