"""One way of reporting progress: messages through ``logging`` (logger ``jamctl``), and a progress
line that is drawn only on a terminal (stderr a TTY), never into logs or pipes. Every progress
line says how far the work is (done/total, percent, elapsed)."""

from __future__ import annotations

import sys
import time
from functools import cache

from jamctl import interrupt


class _Log:
    """The ``jamctl`` logger, with ``logging`` imported only when a message can be seen.

    While nothing in the process has imported ``logging``, no handler can exist, and the module's
    default (its "last resort" handler) shows WARNING and above only: an INFO or DEBUG message is
    then dropped without importing ``logging`` (3 ms with its imports), as ``logging`` itself
    would drop it. Everything else goes to ``logging.getLogger("jamctl")``."""

    @staticmethod
    def logger():
        import logging

        return logging.getLogger("jamctl")

    def info(self, msg, *args, **kwargs) -> None:
        if "logging" in sys.modules:
            self.logger().info(msg, *args, **kwargs)

    def debug(self, msg, *args, **kwargs) -> None:
        if "logging" in sys.modules:
            self.logger().debug(msg, *args, **kwargs)

    def __getattr__(self, name):
        return getattr(self.logger(), name)


log = _Log()


@cache
def _stderr_handler() -> type:
    """The handler class that writes to whatever ``sys.stderr`` is at the time of the message,
    nothing once the job is interrupted (defined on first use, with ``logging``)."""
    import logging

    class StderrHandler(logging.StreamHandler):
        def emit(self, record):
            if not interrupt.signalled():  # an interrupted job's last line is "interrupted"
                super().emit(record)

        @property
        def stream(self):
            return sys.stderr

        @stream.setter
        def stream(self, value):
            pass

    return StderrHandler


def setup_cli_logging(quiet: bool) -> None:
    """CLI: messages to stderr as plain lines (WARNING only when ``quiet``)."""
    import logging

    logger, handler = log.logger(), _stderr_handler()
    if not any(isinstance(h, handler) for h in logger.handlers):
        h = handler()
        h.setFormatter(logging.Formatter("%(message)s"))
        logger.addHandler(h)
    logger.setLevel(logging.WARNING if quiet else logging.INFO)
    logger.propagate = False


#: Progress callbacks of API users (:func:`on_progress`).
_CALLBACKS: list = []


def on_progress(callback=None) -> None:
    """Call ``callback(label, done, total)`` at every progress update of long work (the cases of
    a simulation, the chunks of a sweep: phase diagrams, uncertainty draws, calibration starts),
    also when ``quiet``, e.g. to drive a notebook's progress bar; ``None`` removes them all."""
    if callback is None:
        _CALLBACKS.clear()
    elif not callable(callback):
        from jamctl.errors import InputError

        raise InputError(f"on_progress: {callback!r} is not callable; allowed: a function or None")
    else:
        _CALLBACKS.append(callback)


def show_progress(on: bool = True, file=None) -> None:
    """Progress bars for long work started from Python (a notebook above all): every update of
    :func:`on_progress` drives a ``tqdm`` bar per label (a widget where ``ipywidgets`` is
    installed, else a text bar; ``file``: where text bars go, default stderr); work whose end
    is not known in advance (IPOPT's iterations) counts up. ``on=False`` closes and removes
    them. Needs ``tqdm`` (the ``notebooks`` extra)."""
    global _BARS
    from jamctl.io.validate import boolean

    on = boolean("show_progress: on", on)
    if _BARS is not None:
        _BARS.close_all()
        if _BARS.callback in _CALLBACKS:
            _CALLBACKS.remove(_BARS.callback)
        _BARS = None
    if not on:
        return
    try:
        import tqdm  # noqa: F401
    except ImportError:
        from jamctl.errors import InputError

        msg = ("show_progress: tqdm is not installed; allowed: pip install tqdm, or "
               "jamctl.on_progress(callback) with a bar of your own")  # fmt: skip
        raise InputError(msg) from None
    _BARS = _Bars(file)
    _CALLBACKS.append(_BARS.callback)


class _Bars:
    """The tqdm bars of :func:`show_progress`, one per label, closed when done."""

    def __init__(self, file):
        try:
            import ipywidgets  # noqa: F401
            from tqdm.notebook import tqdm
        except ImportError:
            from tqdm import tqdm
        self.tqdm, self.file, self.open = tqdm, file, {}

    def callback(self, label: str, done: float, total: float | None) -> None:
        bar = self.open.get(label)
        if bar is not None and done < bar.n:  # the same label again: a new piece of work
            bar.close()
            bar = None
        if bar is None:
            bar = self.open[label] = self.tqdm(total=total, desc=label, file=self.file,
                                               leave=True)  # fmt: skip
        if bar.total is None and total is not None:  # open-ended work that has ended
            bar.total = total
        bar.update(done - bar.n)
        if total is not None and done >= total:
            bar.close()
            del self.open[label]

    def close_all(self) -> None:
        for bar in self.open.values():
            bar.close()
        self.open.clear()


_BARS: _Bars | None = None


def verbose() -> bool:
    """Whether jamctl's INFO messages are shown (the CLI without ``--quiet``): where work that
    has no ``quiet`` of its own draws its terminal line."""
    if "logging" not in sys.modules:
        return False
    import logging

    return log.logger().isEnabledFor(logging.INFO)


class ProgressLine:
    """``label: done/total (percent, elapsed s)`` redrawn in place on a terminal only (``total``
    None: work whose end is not known, ``label: done unit (elapsed s)``).

    Drawn at most every ``interval`` seconds and only after ``delay`` seconds of work (short jobs
    stay silent); :meth:`close` ends the line."""

    def __init__(
        self,
        total: float | None,
        label: str,
        quiet: bool = False,
        unit: str = "",
        delay: float = 1.0,
        interval: float = 0.2,
    ):
        self.total, self.label, self.unit = total, label, unit
        self.show = not quiet and sys.stderr.isatty()
        self.delay, self.interval = delay, interval
        self.t0 = time.perf_counter()
        self.last = -1e9
        self.drawn = False
        self.done = 0.0

    @property
    def watched(self) -> bool:
        """Whether anyone sees this line: a terminal, or a callback (:func:`on_progress`)."""
        return self.show or bool(_CALLBACKS)

    def update(self, n: float = 1.0) -> None:
        self.set(self.done + n)

    def set(self, done: float) -> None:
        interrupt.check()  # a signal swallowed inside C code still stops the job here
        self.done = done
        for cb in _CALLBACKS:
            cb(self.label, done, self.total)
        now = time.perf_counter()
        if not self.show or now - self.t0 < self.delay or now - self.last < self.interval:
            return
        self.last = now
        if self.total is None:
            text = f"{self.label}: {done:.4g}{self.unit} ({now - self.t0:.1f} s)"
        else:
            pct = 100.0 * done / self.total if self.total else 100.0
            text = (f"{self.label}: {done:.4g}/{self.total:.4g}{self.unit} "
                    f"({pct:.0f} %, {now - self.t0:.1f} s)")  # fmt: skip
        sys.stderr.write(f"\r  {text}\033[K")
        sys.stderr.flush()
        self.drawn = True

    def close(self) -> None:
        if self.total is None and self.done:  # the end of open-ended work: its total is known
            self.total = self.done
            for cb in _CALLBACKS:
                cb(self.label, self.done, self.total)
        if self.drawn:
            sys.stderr.write("\n")
            sys.stderr.flush()
            self.drawn = False
