"""A result read back from its directory (:func:`jamctl.load_result`) answers from files a
user could have edited. Their digests are checked against the directory's marker, but a marker
can be rewritten, and a directory written before markers held digests is read unchecked. So a
read-back result is checked by reading it: every property once at load, and every method while
it runs. Content that does not have the shape jamctl writes (a missing key, text where a number
belongs, a short row) is an :class:`~jamctl.errors.InputError` naming the directory (the
file where it is known), never a ``KeyError`` or ``TypeError`` from deep inside.

A result computed in the same process is not guarded: an error there is jamctl's own.
"""

from __future__ import annotations

import functools
import inspect
from pathlib import Path

from jamctl.errors import InputError, JamctlError

#: What malformed content raises when it is read (numpy's errors derive from these).
DATA_ERRORS = (KeyError, IndexError, TypeError, ValueError, AttributeError, ArithmeticError)
#: The attribute a read-back result holds: the directory it was read from.
SOURCE = "_source"


def altered(source: Path, err: Exception) -> InputError:
    """The one-line error of a result read back from the directory ``source`` whose files are
    not as jamctl wrote them; ``err`` is what reading them raised."""
    if isinstance(err, KeyError) and err.args:
        what = f"{err.args[0]}: missing"
    else:
        what = " ".join(str(err).split())[:120] or type(err).__name__
    return InputError(f"{source}: {what}; allowed: the files as jamctl wrote them (unaltered)")


def file_path(result, name: str) -> str:
    """The file ``name`` of ``result`` as a message names it: in its directory if read back."""
    source = getattr(result, SOURCE, None)
    return str(source / name) if source is not None else name


def guard(result, source: Path):
    """Mark ``result`` as read back from ``source`` and read each of its properties once (and
    those of its cases), so that a malformed file fails at load; returns ``result``."""
    for obj in (result, *getattr(result, "cases", ())):
        object.__setattr__(obj, SOURCE, Path(source))
        for name, _ in inspect.getmembers(type(obj), lambda a: isinstance(a, property)):
            if not name.startswith("_"):
                getattr(obj, name)
    return result


def _checked(fn):
    """``fn`` (a method or a property's getter) with the read-back rule of the module doc."""

    @functools.wraps(fn)
    def run(self, *args, **kwargs):
        source = getattr(self, SOURCE, None)
        if source is None:
            return fn(self, *args, **kwargs)
        try:
            return fn(self, *args, **kwargs)
        except JamctlError:
            raise
        except DATA_ERRORS as err:
            if isinstance(err, TypeError):
                try:  # a call with the wrong arguments is the caller's, not the file's
                    inspect.signature(fn).bind(self, *args, **kwargs)
                except TypeError:
                    raise err from None
            raise altered(source, err) from None

    return run


def read_back_safe(cls):
    """Class decorator: every public method and property of ``cls`` (its own, not inherited:
    decorate each class) follows the read-back rule of the module doc."""
    for name, attr in list(vars(cls).items()):
        if name.startswith("_"):
            continue
        if isinstance(attr, property):
            setattr(cls, name, property(_checked(attr.fget), doc=attr.__doc__))
        elif inspect.isfunction(attr):
            setattr(cls, name, _checked(attr))
    return cls
