"""A status file rewritten from a real-time loop without the loop ever touching the disk.

Creating, writing and renaming a file can block for tens of milliseconds on a busy disk (writeback
throttling, the filesystem journal): long enough to make a 500 Hz loop miss a few dozen periods. The loop
hands the text over (a reference swap under a lock); one background thread writes the newest text it has (tmp file, then an atomic rename, so a reader never sees half a file). Older texts not
yet written are dropped: a status file says "now", not "history".
"""

from __future__ import annotations

import threading
from pathlib import Path


class StatusFile:
    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._tmp = self.path.with_suffix(".tmp")
        self._text: str | None = None
        self._cv = threading.Condition()
        self._closed = False
        self.errors = 0  # writes that failed (a full disk): counted, never raised into the loop
        self._thread = threading.Thread(target=self._run, name="status-file", daemon=True)
        self._thread.start()

    def submit(self, text: str) -> None:
        """From the loop: the newest status; returns at once."""
        with self._cv:
            self._text = text
            self._cv.notify()

    def _run(self) -> None:
        # in a real-time process realtime.ThreadAdopter runs this thread one below the tick thread: a CPU hog
        # never preempts it while it holds the GIL
        while True:
            with self._cv:
                while self._text is None and not self._closed:
                    self._cv.wait()
                text, self._text = self._text, None
                closed = self._closed
            if text is not None:
                self._write(text)
            if closed and text is None:
                return

    def _write(self, text: str) -> None:
        try:
            self._tmp.write_text(text)
            self._tmp.replace(self.path)
        except OSError:
            self.errors += 1

    def close(self, final: str | None = None) -> None:
        """Write ``final`` (or the last submitted text) and stop the thread; the file is complete after."""
        with self._cv:
            if final is not None:
                self._text = final
            self._closed = True
            self._cv.notify()
        self._thread.join(timeout=10.0)
