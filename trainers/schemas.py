"""Hydra structured configs made from the library's dataclasses: one source for every default.

The library's settings dataclasses (:class:`rbpf.filter.FilterConfig`,
:class:`datamodules.synthetic.SequenceConfig`, :class:`datamodules.augment_config.AugmentConfig`) hold every field
and its default. :func:`register` stores a schema of each in Hydra's ConfigStore, and the YAML files that configure
them list it first in their defaults, so a YAML file holds only what differs from the dataclass. Every field can
then be overridden on the command line without ``+`` (it exists), a key without a field fails at composition (the
node is a struct), and a value of the wrong type fails there too, in one line naming the key.

    conf/filter/rgb.yaml:        defaults: [/schema/filter@_here_, _self_]      → FilterConfig (+ the plusplus ``source``)
    conf/data/synthetic.yaml:    defaults: [/schema/synthetic@_here_, _self_]   → SequenceConfig
    conf/data/synthetic_easy.yaml, _hard.yaml: /schema/synthetic_<name>     → SequenceConfig.from_preset(name)
    conf/data/render_ae.yaml:    defaults: [/schema/augment@augment, _self_]    → its augment node: AugmentConfig

``rbpf/`` never imports Hydra: the schemas are made here, from the dataclasses' fields, at import time of
``trainers`` (every entry point is ``python -m trainers.…``).
"""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any, Optional

__all__ = ["schema_of", "register", "SCHEMAS"]


def _field_type(hint) -> Any:
    """The OmegaConf type of a dataclass field's type hint: plain scalars as they are, ``X | None`` as
    ``Optional[X]``, tuples and lists as ``list[Any]`` (YAML lists), anything else ``Any``."""
    if hint in (int, float, str, bool):
        return hint
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(hint)) == 2:
            inner = _field_type(args[0])
            return Optional[inner] if inner is not Any else Any
        return Any
    if hint in (tuple, list) or origin in (tuple, list):
        return typing.List[Any]
    return Any


def _plain(value):
    """Tuples (nested too) as lists: what a YAML list is."""
    return [_plain(v) for v in value] if isinstance(value, (tuple, list)) else value


def _default(f: dataclasses.Field):
    value = _plain(f.default if f.default is not dataclasses.MISSING else f.default_factory())
    if isinstance(value, (list, dict)):
        return dataclasses.field(default_factory=lambda v=value: _plain(v) if isinstance(v, list) else dict(v))
    return value


def schema_of(cls, extra: tuple = (), target: str | None = None) -> type:
    """A dataclass with ``cls``'s init fields and defaults (types made OmegaConf-friendly), plus ``extra``
    fields ``(name, type, default)`` and, with ``target``, a ``_target_`` field holding it (for
    ``hydra.utils.instantiate``)."""
    hints = typing.get_type_hints(cls)
    specs = [(f.name, _field_type(hints.get(f.name, Any)), _default(f)) for f in dataclasses.fields(cls) if f.init]
    if target is not None:
        specs.insert(0, ("_target_", str, target))
    return dataclasses.make_dataclass(f"{cls.__name__}Schema", specs + list(extra))


def _schemas() -> dict[tuple[str, str], Any]:
    from datamodules.augment_config import AugmentConfig
    from datamodules.synthetic import PRESETS, SequenceConfig
    from rbpf.filter import FilterConfig

    # PoseRBPF++'s pose source rides in the filter node (conf/filter/plusplus.yaml); trainers.track splits it off
    source = ("source", Optional[Any], None)
    synthetic = schema_of(SequenceConfig, target="datamodules.synthetic.SequenceConfig")
    out: dict[tuple[str, str], Any] = {
        ("schema", "filter"): schema_of(FilterConfig, extra=(source,)),
        ("schema", "synthetic"): synthetic,
        ("schema", "augment"): schema_of(AugmentConfig),
    }
    # the difficulty presets (conf/data/synthetic_<name>.yaml): SequenceConfig.from_preset, the one copy of them
    for name in PRESETS:
        if name != "medium":
            values = dataclasses.asdict(SequenceConfig.from_preset(name))
            out[("schema", f"synthetic_{name}")] = synthetic(**{k: _plain(v) for k, v in values.items()})
    return out


#: (group, name) → schema (a dataclass, or an instance of one for a preset), filled by :func:`register`.
SCHEMAS: dict[tuple[str, str], Any] = {}


def register() -> None:
    """Store the schemas in Hydra's ConfigStore (idempotent)."""
    if SCHEMAS:
        return
    from hydra.core.config_store import ConfigStore

    store = ConfigStore.instance()
    for (group, name), schema in _schemas().items():
        store.store(group=group, name=name, node=schema)
        SCHEMAS[(group, name)] = schema
