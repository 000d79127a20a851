"""The run profiles (``quick``, ``paper``): YAML files in the repository's ``configs/`` folder, installed as
the package ``benchmark.profiles`` (see ``pyproject.toml``) and read by ``benchmark.train.config``."""
