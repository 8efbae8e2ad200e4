"""Node parameters as a schema: a frozen dataclass whose fields carry their description.

    @dataclass(frozen=True)
    class SimParams:
        robot: str = param("ur5", "robot model: ur5 or panda")

    params = declare_params(node, SimParams)   # declares every field, reads them once

Works without rclpy for the dataclass side (`param`), so cores can reuse the schema.
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

T = TypeVar("T")


def param(default: Any, description: str, **kwargs: Any) -> Any:
    """A dataclass field with a default and a description (shown by `ros2 param describe`)."""
    if isinstance(default, list | dict):
        return dataclasses.field(
            default_factory=lambda: list(default) if isinstance(default, list) else dict(default),
            metadata={"description": description, **kwargs},
        )
    return dataclasses.field(default=default, metadata={"description": description, **kwargs})


def declare_params(node, schema: type[T]) -> T:
    """Declare every field of `schema` on `node` and return the values read once."""
    from rcl_interfaces.msg import ParameterDescriptor

    values = {}
    for f in dataclasses.fields(schema):
        if f.default is not dataclasses.MISSING:
            default = f.default
        else:
            default = f.default_factory()  # type: ignore[misc]
        desc = ParameterDescriptor(description=f.metadata.get("description", ""))
        if node.has_parameter(f.name):  # use_sim_time is predeclared by rclpy
            values[f.name] = node.get_parameter(f.name).value
            continue
        values[f.name] = node.declare_parameter(f.name, default, desc).value
    return schema(**values)
