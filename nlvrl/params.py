"""Plugin property readers shared across layers (media and integrators)."""
import math


def read_integer(props, key, default, minimum=None):
    """``props[key]`` (or ``default``) as an int; a ValueError naming ``key`` for a bool, NaN,
    infinity, non-integer, or a value below ``minimum``."""
    value = props.get(key, default)
    valid = (not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value)
             and int(value) == value and (minimum is None or value >= minimum))
    if not valid:
        bound = f" >= {minimum}" if minimum is not None else ""
        raise ValueError(f"{key}: must be an integer{bound}, got {value}")
    return int(value)


def read_choice(props, key, default, choices):
    """``props[key]`` (or ``default``), which must be one of ``choices``; a ValueError naming
    ``key`` and the allowed values otherwise."""
    value = props.get(key, default)
    if value not in choices:
        raise ValueError(f"{key}: unknown value {value!r}; allowed: {', '.join(choices)}")
    return value
