"""Entry points (``python -m trainers.<name>``): they compose Hydra configs and call the library.

Importing the package registers the structured-config schemas the YAML files build on (:mod:`trainers.schemas`).
"""

from trainers.schemas import register as _register_schemas

_register_schemas()
