"""What a run is configured with.

- :mod:`~objectfusion.config.schema`: the run configuration, one dataclass section per stage;
- :mod:`~objectfusion.config.yaml_io`: YAML files and ``--set key=value`` overrides to and from
  those dataclasses, with errors naming the key and the expected type;
- :mod:`~objectfusion.config.default_yaml`: writes ``configs/default.yaml`` from the dataclasses'
  comments (``python -m objectfusion.config.default_yaml > configs/default.yaml``).
"""

from objectfusion.config.schema import OutputConfig, RunConfig, RuntimeConfig, load_run_config, slam_config
from objectfusion.config.yaml_io import ConfigError

__all__ = ["ConfigError", "OutputConfig", "RunConfig", "RuntimeConfig", "load_run_config", "slam_config"]
