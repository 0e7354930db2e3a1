"""One vocabulary for the settings: a component's config takes its values from a run's by name.

A setting has one name from the command line (``mbhi train --set lookahead_steps=10``) to the code that reads
it (``InterceptorConfig.lookahead_steps``): :class:`core.config.HyperParams` is composed of the components'
own settings classes (``core.safety.interceptor_config``, ``core.safety.exploration``,
``core.safety.unsafe_density``), and :func:`project` builds a component's config from the run's values with
no table of renames. What a run derives rather than sets (the MPC's seed is the run's seed, HIRL's look-ahead
is one step) is passed by the code that derives it, under the same field names.
"""

from __future__ import annotations

from typing import Any, TypeVar

from pydantic import BaseModel

Config = TypeVar("Config", bound=BaseModel)


def project(config_type: type[Config], source: BaseModel, **derived: Any) -> Config:
    """``config_type`` with each field that ``source`` has by the same name taken from it, each nested config
    field that ``source`` lacks projected from ``source`` alike, the other fields at their defaults, and
    ``derived`` on top; validated.

    Args:
        config_type: the component's config class.
        source: the run's values (a ``HyperParams``) or another config whose fields share the names.
        derived: values the caller derives for this component (same field names).

    Raises:
        pydantic.ValidationError: a value the component refuses (``"auto"`` where it takes a bool), or a
            ``derived`` name it does not have.
    """
    values: dict[str, Any] = {}
    for name, field in config_type.model_fields.items():
        if name in derived:
            continue
        if name in type(source).model_fields:
            values[name] = getattr(source, name)
        elif isinstance(field.annotation, type) and issubclass(field.annotation, BaseModel):
            values[name] = project(field.annotation, source)
    return config_type(**values, **derived)
