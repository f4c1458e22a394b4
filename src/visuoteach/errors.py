"""The exceptions visuoteach raises on bad input.

Every error the library raises for input it cannot use derives from :class:`VisuoteachError`, so the
command line can turn it into a one-line message and a non-zero exit code. Errors about values (a
degenerate point set, a NaN pose) also derive from :class:`ValueError`, so plain Python callers can catch
them the ordinary way.
"""


class VisuoteachError(Exception):
    """Base class of every error visuoteach raises on input it cannot use."""


class InvalidInputError(VisuoteachError, ValueError):
    """A value is malformed: wrong shape, NaN or infinite entries, not a rigid transform."""


class DegenerateInputError(InvalidInputError):
    """The input is well formed but does not determine the answer (too few or collinear points)."""


class DataNotFoundError(VisuoteachError, FileNotFoundError):
    """A file or data folder that the call needs does not exist."""


class TaskRefused(InvalidInputError):
    """A cell cannot do the task as set up (a registration beyond its arm's expected error, no start posture
    inside the joint limits): refused before the first motion, with the reason."""


def yaml_problem(exc: Exception) -> str:
    """A YAML parser's error on one line: ``line L, column C: problem`` (PyYAML's own text spans several,
    with a caret drawing under a copy of the line)."""
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None) or " ".join(str(exc).split())
    where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
    return f"{where}{' '.join(str(problem).split())}"


def read_yaml(path, error: type[InvalidInputError] = InvalidInputError):
    """The YAML document in the file ``path`` (None for an empty one); a file that is not UTF-8 text or not
    YAML is an ``error`` naming the file, on one line (:func:`yaml_problem`)."""
    import yaml

    try:
        return yaml.safe_load(path.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not UTF-8 text (byte {exc.start})") from None
    except yaml.YAMLError as exc:
        raise error(f"{path}: not valid YAML ({yaml_problem(exc)})") from None
    except RecursionError:
        raise error(f"{path}: YAML nested too deep") from None
