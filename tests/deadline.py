"""A time limit for one block of a test: fail instead of hanging CI (SIGALRM, main thread)."""

import contextlib
import signal


@contextlib.contextmanager
def deadline(seconds: int = 20):
    """Raise AssertionError if the block does not finish within ``seconds`` (a hang)."""

    def boom(*_):
        raise AssertionError(f"did not finish within {seconds} s (a hang)")

    old = signal.signal(signal.SIGALRM, boom)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
