"""What went wrong, in one line: the root cause of an exception chain, for the command lines.

``mi.render`` re-raises a plugin's exception inside ``drjit.custom`` as a
RuntimeError whose message only says "(see above)", with the real exception
as its ``__cause__``; ``mi.load_dict`` puts a Python plugin's message on the
last line of its own. :func:`root_cause` follows the chain to its start and
:func:`one_line` gives that exception's last non-empty line.
"""
import sys
import traceback


def root_cause(error):
    """The first exception of the ``__cause__`` chain that led to ``error``."""
    seen = set()
    while error.__cause__ is not None and id(error) not in seen:
        seen.add(id(error))
        error = error.__cause__
    return error


def one_line(error):
    """The root cause's message in one line (its last non-empty line), or its type's name."""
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
    """Whether the root cause is bad input: a ValueError, also one that ``mi.load_dict``
    reported inside its own RuntimeError (its last line names it)."""
    return isinstance(root_cause(error), ValueError) or one_line(error).startswith("ValueError")


def report(prog, error, debug=False):
    """Print ``error`` for a command line: its root cause in one line, after the whole
    traceback when ``debug``. Returns the exit status (:func:`exit_status`)."""
    if debug:
        traceback.print_exception(error)
    print(f"{prog}: error: {one_line(error)}", file=sys.stderr)
    return exit_status(error)
