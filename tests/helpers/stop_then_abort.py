"""``gem-mjx train`` (the CLI's own ``main``) whose checkpoint after a stop request waits for a
second Ctrl-C: the window in which a second SIGINT must abort, held open for the test.

    python tests/helpers/stop_then_abort.py run_dir=RUN_DIR [key=value ...]

Without it the window is a chunk of a tiny job and one small checkpoint: a second SIGINT sent
once "stop requested" is read could land after the run had finished or after its signal
handlers were restored, and the test failed now and then. Once the first SIGINT is taken, the
stop's checkpoint prints a line and sleeps (up to 10 minutes, a sleep that a signal interrupts);
tests/test_checkpoints.py sends the second SIGINT after that line. Exits with the CLI's status.
"""

import sys
import time

from gem_mjx import cli
from gem_mjx.host import checkpoint, loop

WAITING = "stop checkpoint: waiting for a second Ctrl-C"

_stop_requested = False
_real_handle = loop._StopFlag._handle
_real_save = checkpoint.Checkpoints.save


def _handle(self, signum, frame):
    global _stop_requested
    _stop_requested = True
    _real_handle(self, signum, frame)


def _save(self, *args, **kwargs):
    if _stop_requested:
        print(WAITING, flush=True)
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline:
            time.sleep(0.05)
    return _real_save(self, *args, **kwargs)


if __name__ == "__main__":
    loop._StopFlag._handle = _handle
    checkpoint.Checkpoints.save = _save
    sys.exit(cli.main(["train", *sys.argv[1:]]))
