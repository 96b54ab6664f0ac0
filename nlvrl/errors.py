"""What went wrong, in one line: the root cause of an exception chain, for the command lines.

``mi.render`` re-raises a plugin's exception inside ``drjit.custom`` as a
RuntimeError whose message only says "(see above)", with the real exception
as its ``__cause__``; ``mi.load_dict`` puts a Python plugin's message on the
last line of its own. :func:`root_cause` follows the chain to its start and
:func:`one_line` gives that exception's last non-empty line, or, for Mitsuba's
"unreferenced property" error (a key no plugin reads, e.g. a misspelt one), one
line naming the keys and the plugin (:func:`unknown_keys`).
"""
import re
import sys
import traceback

_UNREFERENCED = re.compile(r'unreferenced propert(?:y|ies) in (?:\w+ )?plugin of type "([^"]+)"')
_BAD_INPUT_NAMES = ("ValueError", "MemoryBudgetError")   # as mi.load_dict's last line names them
_UNREFERENCED_KEY = re.compile(r'^\s*- \w+ "([^"]+)"', re.MULTILINE)


def root_cause(error):
    """The first exception of the ``__cause__`` chain that led to ``error``."""
    seen = set()
    while error.__cause__ is not None and id(error) not in seen:
        seen.add(id(error))
        error = error.__cause__
    return error


def unknown_keys(error):
    """``(plugin type, [keys])`` when the root cause is Mitsuba's "unreferenced property"
    error (keys that the plugin did not read), else None."""
    message = str(root_cause(error))
    plugin = _UNREFERENCED.search(message)
    return (plugin.group(1), _UNREFERENCED_KEY.findall(message)) if plugin else None


def one_line(error):
    """The root cause's message in one line (its last non-empty line), or its type's name;
    Mitsuba's unreferenced properties as the keys and the plugin that does not take them."""
    unknown = unknown_keys(error)
    if unknown:
        plugin, keys = unknown
        return (f"{plugin}: unknown parameter{'s' if len(keys) > 1 else ''} {', '.join(map(repr, keys))} "
                "(Mitsuba: unreferenced property; see the plugin's parameter table)")
    cause = root_cause(error)
    lines = [line.strip() for line in str(cause).splitlines() if line.strip()]
    return lines[-1] if lines else type(cause).__name__


def exit_status(error):
    """2 when the root cause is bad input (:func:`is_bad_input`), 1 for other failures."""
    return 2 if is_bad_input(error) else 1


def log_to_stderr():
    """Send Mitsuba's log (warnings, progress) to stderr, so that stdout carries only a
    command's own output (its JSON record)."""
    import mitsuba as mi

    class StderrAppender(mi.Appender):
        def append(self, level, text):
            print(text, file=sys.stderr, flush=True)

        def log_progress(self, progress, name, formatted, eta, ptr=None):
            pass

    logger = mi.logger()
    logger.clear_appenders()
    logger.add_appender(StderrAppender())


def is_bad_input(error):
    """Whether the root cause is bad input: a ValueError (a refused memory budget included),
    also one that ``mi.load_dict`` reported inside its own RuntimeError (its last line names
    it), or a key that no plugin reads (:func:`unknown_keys`)."""
    return (isinstance(root_cause(error), ValueError) or one_line(error).startswith(_BAD_INPUT_NAMES)
            or unknown_keys(error) is not None)


def report(prog, error, debug=False):
    """Print ``error`` for a command line: its root cause in one line, after the whole
    traceback when ``debug``. Returns the exit status (:func:`exit_status`)."""
    if debug:
        traceback.print_exception(error)
    print(f"{prog}: error: {one_line(error)}", file=sys.stderr)
    return exit_status(error)
