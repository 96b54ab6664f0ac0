"""Plugin property readers shared across layers (media and integrators).

Each reads one property (or its default), checks its type and range, and
raises a ValueError that names the property, the value and what is allowed.
A boolean is a boolean (the strings "true" and "false" are read as such,
never as truthy strings); a number is a finite number, never a string.
"""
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


def read_bool(props, key, default):
    """``props[key]`` (or ``default``) as a bool: a bool, or the string "true" or "false"
    (any case); a ValueError naming ``key`` for anything else (numbers included)."""
    value = props.get(key, default)
    if isinstance(value, bool):
        return value
    if isinstance(value, str) and value.strip().lower() in ("true", "false"):
        return value.strip().lower() == "true"
    raise ValueError(f"{key}: must be a boolean (true or false), got {value!r}")


def read_float(props, key, default, minimum=None, maximum=None, exclusive_minimum=False):
    """``props[key]`` (or ``default``) as a finite float in [``minimum``, ``maximum``]
    (``exclusive_minimum``: above ``minimum``); a ValueError naming ``key`` and the range
    for a string, a bool, NaN, infinity or a value out of range."""
    value = props.get(key, default)
    number = not isinstance(value, (bool, str)) and isinstance(value, (int, float))
    low_ok = minimum is None or (value > minimum if exclusive_minimum else value >= minimum) if number else False
    if not (number and math.isfinite(value) and low_ok and (maximum is None or value <= maximum)):
        raise ValueError(f"{key}: must be a finite number{_range(minimum, maximum, exclusive_minimum)}, "
                         f"got {value!r}")
    return float(value)


def _range(minimum, maximum, exclusive_minimum):
    if minimum is None and maximum is None:
        return ""
    if maximum is None:
        return f" {'>' if exclusive_minimum else '>='} {minimum:g}"
    if minimum is None:
        return f" <= {maximum:g}"
    return f" in {'(' if exclusive_minimum else '['}{minimum:g}, {maximum:g}]"


def named_factory(plugin, cls):
    """The ``mi.register_*`` factory of ``cls`` whose bad-input errors (ValueError) name
    ``plugin`` first, so a message reads "plugin: parameter: ...", whichever reader raised it."""
    def construct(props):
        try:
            return cls(props)
        except ValueError as error:
            if str(error).startswith(f"{plugin}:"):
                raise
            raise ValueError(f"{plugin}: {error}") from error
    return construct
