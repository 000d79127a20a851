"""forscene-bench model zoo: the paper's networks and the rule floors / physics ceiling (see ``benchmark.registry``).

Importing this package registers every model (the registry imports it through the ``forscene_bench.models``
entry point): ``cnn_rnn`` (the paper's CNN-RNN family), ``rules`` (chance, most_frequent, force_direction,
force_lookup), ``physics_oracle`` and ``scene_features`` (the two ceilings); the paper's Table 1 baselines
``regression`` (regression_alexnet, regression_resnet) and ``nearest_neighbour`` (nearest_neighbour_alexnet,
nearest_neighbour_resnet).
"""

# importing a model module registers its models
from baselines import cnn_rnn, feedback_net, physics_oracle, rules  # noqa: F401  (the paper's networks, the rules)
from baselines import nearest_neighbour, regression  # noqa: F401  (the Table 1 baselines)
from baselines import depth_geometry, scene_features  # noqa: F401  (geometry from the depth; a ceiling)
