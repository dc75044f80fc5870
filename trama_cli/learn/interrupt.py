"""Ctrl-C (SIGINT) and SIGTERM during training: stop at the next round boundary with a checkpoint.

The first signal only records a stop request; the training loop checks it between rounds, writes the
latest checkpoint (with the replay buffer) and returns, so `trama train --resume` continues exactly. A
second signal does not wait for the round: it raises KeyboardInterrupt at once, and the run keeps its
previous checkpoint (checkpoints are written atomically, so none is ever half-written).

A process started with SIGINT ignored keeps ignoring it: that is how a shell starts a background job of a
script (`trama train ... &` in a job script, `nohup`), so a Ctrl-C meant for the script's foreground does
not stop it. SIGTERM (`kill PID`) still checkpoints and exits 130. The sweep follows the same rule.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def handled_stop_signals() -> tuple[int, ...]:
    """The stop signals to take over now: SIGTERM always, SIGINT unless this process inherited it ignored."""
    return tuple(s for s in STOP_SIGNALS if not (s == signal.SIGINT and signal.getsignal(s) == signal.SIG_IGN))


class StopRequest:
    """Set by the first stop signal; `signal_name` says which one (None while none arrived)."""

    def __init__(self) -> None:
        self.signum: int | None = None

    def __call__(self) -> bool:
        return self.signum is not None

    @property
    def signal_name(self) -> str | None:
        return None if self.signum is None else signal.Signals(self.signum).name


@contextmanager
def stop_on_signals() -> Iterator[StopRequest]:
    """Within the block, SIGINT/SIGTERM request a stop instead of killing the process; handlers restored after.

    Outside the main thread (where Python cannot install handlers) the request never fires."""
    request = StopRequest()
    if threading.current_thread() is not threading.main_thread():
        yield request
        return

    def handle(signum: int, frame: FrameType | None) -> None:
        if request.signum is not None:  # asked twice: stop now, without waiting for the round to end
            raise KeyboardInterrupt
        request.signum = signum

    previous = {s: signal.signal(s, handle) for s in handled_stop_signals()}
    try:
        yield request
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
